"""A worker thread that always processes the newest item, never a queue of old ones."""
from __future__ import annotations

import threading
from typing import Any, Callable


class LatestWorker:
    """
    A worker thread fed by a one-slot mailbox, so slow processing never builds a queue.

    :meth:`put` replaces an item not yet taken (counted in `coalesced`) and the thread calls
    ``handler(item)`` for the newest one. Exceptions from the handler are passed to `on_error`
    (default: re-raised in the thread, which would end it) so one bad item never stops the
    node.
    """

    def __init__(self, handler: Callable[[Any], None], name: str,
                 on_error: Callable[[Exception], None] | None = None):
        self._handler, self._on_error = handler, on_error
        self._cv = threading.Condition()
        self._item, self._has_item, self._stop = None, False, False
        self.coalesced = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, item, skipped: int = 0) -> None:
        """Offer the newest item; `skipped` counts older items the caller dropped itself."""
        with self._cv:
            self.coalesced += skipped + (1 if self._has_item else 0)
            self._item, self._has_item = item, True
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._has_item and not self._stop:
                    self._cv.wait(0.5)
                if self._stop:
                    return
                item, self._item, self._has_item = self._item, None, False
            try:
                self._handler(item)
            except Exception as exc:
                if self._on_error is None:
                    raise
                self._on_error(exc)

    def stop(self, timeout: float = 2.0) -> None:
        """End the thread (an item not yet taken is dropped) and wait up to `timeout` s."""
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=timeout)
