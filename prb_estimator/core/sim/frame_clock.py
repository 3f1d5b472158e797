"""
The stamps of a simulated camera whose world is solved slower than it is shown.

The rig is quasi-static: under the currents that arrived at t_a it is at their equilibrium from
t_a on. Its solve takes wall time, so a camera's tick at t comes either

- when the newest currents are solved: the frame shows their state, which holds at t: stamped t;
- or while they are being solved: the world at t is at their equilibrium, which is not known yet.
  The tick's frame waits for that solve (it is pending) and is rendered once it is done, stamped
  t, the moment it was taken (a late frame: rendered a solve's time after its stamp). Rendered at
  once, it would show the state before with the stamp of the new currents' field.

One tick waits at a time: a newer tick while one is pending replaces it, and a pending tick whose
currents the rig never solves (newer ones overtook them) is dropped. Such a tick has no frame
(`held`): while solves last longer than a camera period, the camera's rate falls.

The coil node repeats its currents at the field rate. The same currents again are no new state:
they keep the arrival of the first (the rig has been at their equilibrium since then), and nothing
is to be solved for them.

Pure Python: sim_rig_node drives it (`camera_stamp: state`); the tests drive it by hand.
"""
from __future__ import annotations

import threading


class FrameClock:
    """When the state a rendered frame shows holds (ns of one clock)."""

    def __init__(self, now_ns: int):
        self._lock = threading.Lock()
        self.arrival_ns = int(now_ns)        # the newest currents' arrival
        self._currents = None                # the newest currents (a tuple of floats)
        self.state_ns = None                 # the arrival of the currents of the state shown
        self.last_frame_ns = 0               # the stamp of the last frame rendered
        self._pending = None                 # (tick, the arrival of its currents): waiting
        self.held = 0                        # ticks with no frame
        self.late = 0                        # frames rendered once their currents were solved

    def command(self, currents, arrival_ns: int) -> int | None:
        """
        Note currents arrived at `arrival_ns`; return that arrival (the solve's key).

        None when they equal the currents noted last: the same state, nothing to solve.
        """
        key = tuple(float(c) for c in currents)
        with self._lock:
            if key == self._currents:
                return None
            self._currents = key
            self.arrival_ns = int(arrival_ns)
            return self.arrival_ns

    def solved(self, arrival_ns: int) -> bool:
        """
        Note that the state shown is now that of the currents that arrived at `arrival_ns`.

        Return whether a pending tick's frame can now be rendered (:meth:`frame` gives it).
        """
        with self._lock:
            self.state_ns = int(arrival_ns)
            if self._pending is not None and self._pending[1] < self.state_ns:
                self._pending = None         # its currents were overtaken, never solved
                self.held += 1
            return self._pending is not None and self._pending[1] == self.state_ns

    def frame(self, now_ns: int) -> int | None:
        """Return the stamp (ns) of a frame to render at `now_ns`; None: none to render now."""
        with self._lock:
            if self._pending is not None and self._pending[1] == self.state_ns:
                stamp, self._pending = self._pending[0], None
                self.late += 1
            elif self.state_ns is not None and self.arrival_ns == self.state_ns:
                stamp = int(now_ns)
            else:                            # the newest currents are being solved: wait
                if self._pending is not None:
                    self.held += 1
                self._pending = (int(now_ns), self.arrival_ns)
                return None
            if stamp <= self.last_frame_ns:
                self.held += 1
                return None
            self.last_frame_ns = stamp
            return stamp


__all__ = ['FrameClock']
