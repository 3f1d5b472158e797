"""
Who may drive the coils: a hardware-style heartbeat gate (no rclpy).

Like the foot pedal that enables a surgical robot: when required, the coils carry current only
while heartbeats keep arriving, each within `timeout` seconds of the previous one (on the
receiving node's clock). A heartbeat must carry a newer stamp than the one before, so a stuck or
replayed message does not hold the gate open. With a `window`, a stamp counts only when it lies
within `window` seconds of the receiving node's clock (either way): a heartbeat stamped far in
the future would otherwise make every later real one "not newer" and lock the operator out, and
one stamped far in the past is an old message. A stamp ahead of the clock by less than the window
holds the later heartbeats off for at most that long (with the coils at zero, the safe side).
When the heartbeats stop the gate closes at once (the caller zeroes the currents); when they
resume it opens again. Not required: always open.
"""
from __future__ import annotations

import math

# coil_field_node's state (coil_state) starts with it while the currents follow commands
COMMANDING = 'commanding'
# why a heartbeat was refused (HeartbeatGate.last_refusal)
STALE_STAMP, OUTSIDE_WINDOW = 'stale_stamp', 'outside_window'


class HeartbeatGate:
    """
    The heartbeat gate: open while accepted heartbeats keep coming within `timeout` s.

    `window` (s, or None for none): how far a heartbeat's stamp may lie from the receiving
    node's clock.
    """

    def __init__(self, required: bool, timeout: float, window: float | None = None):
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f'heartbeat_timeout must be positive, got {timeout}')
        if window is not None and not (math.isfinite(window) and window > 0):
            raise ValueError(f'heartbeat_window must be positive, got {window}')
        self.required, self.timeout = bool(required), float(timeout)
        self.window = None if window is None else float(window)
        self.last_rx = None            # receipt time (s) of the newest accepted heartbeat
        self.last_stamp_ns = None
        self.beats = self.refused = self.lapses = self.outside_window = 0
        self.last_refusal = ''         # STALE_STAMP or OUTSIDE_WINDOW: the newest refusal's kind
        self._open = False

    def beat(self, now: float, stamp_ns: int, clock_ns: int | None = None) -> str | None:
        """
        Take one heartbeat received at `now` (s) with header stamp `stamp_ns`.

        `clock_ns`: the receiving node's clock at receipt (the time the stamps are compared
        with), needed with a window. Returns the reason when it is refused (outside the window,
        or not newer than the previous one), else None.
        """
        if self.window is not None:
            if clock_ns is None:
                raise ValueError('a heartbeat gate with a window needs the clock (clock_ns)')
            offset = (int(stamp_ns) - int(clock_ns)) * 1e-9
            if abs(offset) > self.window:
                self.refused += 1
                self.outside_window += 1
                self.last_refusal = OUTSIDE_WINDOW
                side = 'ahead of' if offset > 0 else 'behind'
                return (f'heartbeat stamp {stamp_ns} ns is {abs(offset):.3g} s {side} the '
                        f'node clock, outside heartbeat_window {self.window:g} s')
        if self.last_stamp_ns is not None and stamp_ns <= self.last_stamp_ns:
            self.refused += 1
            self.last_refusal = STALE_STAMP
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
        """Return the time (s) since the newest accepted heartbeat (inf: none yet)."""
        return math.inf if self.last_rx is None else max(0.0, now - self.last_rx)
