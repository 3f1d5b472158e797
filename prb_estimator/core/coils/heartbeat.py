"""
Who may drive the coils: a hardware-style heartbeat gate (no rclpy).

Like the foot pedal that enables a surgical robot: when required, the coils carry current only
while heartbeats keep arriving, each within `timeout` seconds of the previous one (on the
receiving node's clock). A heartbeat must carry a newer stamp than the one before, so a stuck or
replayed message does not hold the gate open. When the heartbeats stop the gate closes at once
(the caller zeroes the currents); when they resume it opens again. Not required: always open.
"""
from __future__ import annotations

import math

# coil_field_node's state (coil_state) starts with it while the currents follow commands
COMMANDING = 'commanding'


class HeartbeatGate:
    def __init__(self, required: bool, timeout: float):
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f'heartbeat_timeout must be positive, got {timeout}')
        self.required, self.timeout = bool(required), float(timeout)
        self.last_rx = None            # receipt time (s) of the newest accepted heartbeat
        self.last_stamp_ns = None
        self.beats = self.refused = self.lapses = 0
        self._open = False

    def beat(self, now: float, stamp_ns: int) -> str | None:
        """
        Take one heartbeat received at `now` (s) with header stamp `stamp_ns`.

        Returns the reason when it is refused (not newer than the previous one), else None.
        """
        if self.last_stamp_ns is not None and stamp_ns <= self.last_stamp_ns:
            self.refused += 1
            return (f'heartbeat stamp {stamp_ns} ns is not newer than the previous '
                    f'{self.last_stamp_ns} ns (a stuck or replayed heartbeat does not count)')
        self.last_rx, self.last_stamp_ns = float(now), int(stamp_ns)
        self.beats += 1
        return None

    def closed_because(self, now: float) -> str:
        """
        Return '' while currents are allowed, else why not.

        A fixed text per cause, so it can be a state; a lapse is counted once per closing.
        """
        if not self.required:
            return ''
        if self.last_rx is None:
            why = 'no heartbeat received yet'
        elif now - self.last_rx > self.timeout:
            why = f'no heartbeat for more than heartbeat_timeout {self.timeout:g} s'
        else:
            self._open = True
            return ''
        if self._open:
            self.lapses += 1
            self._open = False
        return why

    def age(self, now: float) -> float:
        return math.inf if self.last_rx is None else max(0.0, now - self.last_rx)
