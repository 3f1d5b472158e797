"""A worker thread that always processes the newest item, never a queue of old ones."""
from __future__ import annotations

import threading
from typing import Any, Callable


class LatestWorker:
    """
    A worker thread fed by one-slot mailboxes, so slow processing never builds a queue.

    :meth:`put` replaces an item not yet taken (counted in `coalesced`) and the thread calls
    ``handler(item)`` for the newest one. With `more` ({slot name: handler}) the thread has a
    mailbox per slot, `put(item, slot=name)`, and takes the first slot that holds an item in
    the order given (those of `more`, then the handler's own): one thread does every kind of
    work, the first kind first (no two threads contending for the interpreter). Exceptions
    from a handler are passed to `on_error` (default: re-raised in the thread, which would end
    it) so one bad item never stops the node.
    """

    MAIN = ''           # the slot of `handler`

    def __init__(self, handler: Callable[[Any], None], name: str,
                 on_error: Callable[[Exception], None] | None = None,
                 more: dict[str, Callable[[Any], None]] | None = None):
        self._handlers = {**(more or {}), self.MAIN: handler}
        self._on_error = on_error
        self._cv = threading.Condition()
        self._items: dict[str, Any] = {}          # slot → its newest item not yet taken
        self._stop = False
        self.coalesced = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, item, skipped: int = 0, slot: str = MAIN) -> None:
        """Offer the newest item; `skipped` counts older items the caller dropped itself."""
        with self._cv:
            self.coalesced += skipped + (1 if slot in self._items else 0)
            self._items[slot] = item
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._items and not self._stop:
                    self._cv.wait(0.5)
                if self._stop:
                    return
                slot = next(s for s in self._handlers if s in self._items)
                item = self._items.pop(slot)
            try:
                self._handlers[slot](item)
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
