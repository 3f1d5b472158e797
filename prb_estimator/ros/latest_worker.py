"""A worker thread that processes the newest items, never a growing queue of old ones."""
from __future__ import annotations

import threading
from collections import deque
from typing import Any, Callable


class LatestWorker:
    """
    A worker thread fed by a mailbox of `depth` slots, so slow processing never builds a queue.

    :meth:`put` adds an item; when the mailbox is full its oldest item is dropped (counted in
    `coalesced`), and the thread calls ``handler(item)`` for the items left, oldest first. With
    one slot (the default) the thread always takes the newest item. Two slots let a stream whose
    items are each processed well within their interval ride out a burst (two items arriving
    within one processing, as a loaded machine delivers them) without losing one, at the cost of
    up to one item's processing in latency. Exceptions from the handler are passed to `on_error`
    (default: re-raised in the thread, which would end it) so one bad item never stops the node.
    """

    def __init__(self, handler: Callable[[Any], None], name: str,
                 on_error: Callable[[Exception], None] | None = None, depth: int = 1):
        if int(depth) < 1:
            raise ValueError(f'depth must be at least 1, got {depth}')
        self._handler, self._on_error = handler, on_error
        self._cv = threading.Condition()
        self._items: deque = deque()
        self._depth = int(depth)
        self._stop = False
        self.coalesced = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, item, skipped: int = 0) -> None:
        """Offer the newest item; `skipped` counts older items the caller dropped itself."""
        with self._cv:
            self.coalesced += skipped
            if len(self._items) >= self._depth:
                self._items.popleft()
                self.coalesced += 1
            self._items.append(item)
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._items and not self._stop:
                    self._cv.wait(0.5)
                if self._stop:
                    return
                item = self._items.popleft()
            try:
                self._handler(item)
            except Exception as exc:
                if self._on_error is None:
                    raise
                self._on_error(exc)

    def stop(self, timeout: float = 2.0) -> None:
        """End the thread (items not yet taken are dropped) and wait up to `timeout` s."""
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=timeout)
