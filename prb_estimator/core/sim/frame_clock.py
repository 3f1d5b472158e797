"""
The stamps of a simulated camera whose world is solved slower than it is shown.

The rig is quasi-static: under the currents that arrived at t_a it is, once solved, at their
equilibrium, and it was so from t_a on. Its solve takes wall time, during which the state shown is
that of the currents before. A frame rendered at t_now then shows

- the newest currents' state, when they are solved: it holds now, stamped t_now;
- while newer currents are being solved, the state of the ones before: it held from their
  arrival t_a until the newer ones arrived. Stamped t_a, it pairs with the field of its own
  moment (the field of those currents, stamped by their command at or before t_a); stamped t_now
  it would pair with the field of another state.

Two frames of one stamp show one moment twice, so a frame whose stamp would not be newer than the
last one's is not rendered: while a solve lasts longer than a camera period, the camera has no new
state to show and its rate falls.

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
        self.held = 0                        # frames not rendered: nothing new to show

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

    def solved(self, arrival_ns: int) -> None:
        """Note that the state shown is now that of the currents that arrived at `arrival_ns`."""
        with self._lock:
            self.state_ns = int(arrival_ns)

    def frame(self, now_ns: int) -> int | None:
        """Return the stamp (ns) of a frame rendered at `now_ns`, None: not to be rendered."""
        with self._lock:
            if self.state_ns is None:
                return None
            stamp = int(now_ns) if self.arrival_ns <= self.state_ns else self.state_ns
            if stamp <= self.last_frame_ns:
                self.held += 1
                return None
            self.last_frame_ns = stamp
            return stamp


__all__ = ['FrameClock']
