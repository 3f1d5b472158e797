"""
From GSV-8 measurement frames to forces: calibration, tare, low-pass filter, decimation.

Pure numpy (no rclpy): F = C · u − F_tare, u the three bridge signals in mV/V on the selected
amplifier channels, C the sensor's 3 × 3 calibration matrix (N per mV/V, from its test report).
Thread-safe: frames arrive from the transport's reader thread, tare and settings from others.

Plausibility: the amplifier cannot output more than 1.05 × its input range (it clips there and
flags saturation), so a selected value beyond ``plausible_limit_mvv`` = 1.05 × input range ×
(1 + PLAUSIBLE_MARGIN) — or not finite — comes from a corrupted frame (a bit flip without a
checksum) and is counted as implausible, never turned into a force. Corruption that stays inside
the range cannot be recognised from one frame without the checksum interface; for such links,
``confirm_tolerance_n`` > 0 publishes a frame only when the next frame's force is within that
tolerance of it (one frame of delay): a lone corrupted frame further off is then dropped.
"""
from __future__ import annotations

import math
import operator
import threading
from typing import Optional, Sequence

import numpy as np

# the amplifier's output limit, × input range (protocol.INT_FULL_SCALE)
INT_FULL_SCALE = 1.05
PLAUSIBLE_MARGIN = 0.05         # beyond the output limit by more than this fraction: corrupted


def check_calibration(values: Sequence[float]) -> np.ndarray:
    """Check nine values, row-major, N per mV/V → 3 × 3 matrix; ValueError when unusable."""
    v = np.asarray(values, dtype=float).ravel()
    if v.size != 9:
        raise ValueError('calibration_matrix needs nine values (3×3, row-major, N per mV/V), '
                         f'got {v.size}')
    if not np.all(np.isfinite(v)):
        raise ValueError('calibration_matrix contains a non-finite value')
    C = v.reshape(3, 3)
    s = np.linalg.svd(C, compute_uv=False)
    if s[0] == 0 or s[-1] / s[0] < 1e-6:
        raise ValueError(f'calibration_matrix is singular or nearly so (singular values {s}); '
                         'a K3D40 matrix has a dominant diagonal of about 16 N/(mV/V)')
    return C


def check_channels(values: Sequence[int], max_channel: int = 8) -> list:
    """Check three distinct amplifier channels (1-based) → 0-based indices; else ValueError."""
    ch = [int(c) for c in values]
    if len(ch) != 3 or len(set(ch)) != 3 or not all(1 <= c <= max_channel for c in ch):
        raise ValueError(f'channels must be three distinct amplifier channels in 1..{max_channel} '
                         f'(the bridges of x, y, z), got {list(values)}')
    return [c - 1 for c in ch]


class ForceProcessor:
    """
    Turn batches of MeasurementFrame into stamped forces (see the module docstring).

    ``process(frames, t_ns)`` returns (stamps_ns (k,), forces (k, 3)) to publish. Frames of one
    read share the receipt time t_ns; they are spread back by the frame period so stamps stay
    strictly increasing and the newest frame carries the receipt time.
    """

    def __init__(self, calibration, channels: Sequence[int], *, cutoff_hz: float = 0.0,
                 publish_rate: float = 0.0, drop_saturated: bool = True,
                 input_range_mvv: float = 3.5, confirm_tolerance_n: float = 0.0):
        self._lock = threading.Lock()
        self.C = check_calibration(calibration)
        self.idx = check_channels(channels)
        self._get = operator.itemgetter(*self.idx)
        self._need = max(self.idx) + 1
        self.cutoff_hz = self._nonneg(cutoff_hz, 'filter cutoff')
        self.publish_rate = self._nonneg(publish_rate, 'publish_rate')
        self.drop_saturated = bool(drop_saturated)
        r = float(input_range_mvv)
        if not (r > 0 and math.isfinite(r)):
            raise ValueError('input_range_mvv must be a finite value > 0 mV/V, '
                             f'got {input_range_mvv}')
        self.input_range_mvv = r
        self.plausible_limit_mvv = INT_FULL_SCALE * r * (1.0 + PLAUSIBLE_MARGIN)
        self.confirm_tolerance_n = self._nonneg(confirm_tolerance_n, 'confirm_tolerance_n')
        # (stamp, F) waiting for the next frame's confirmation
        self._pending: Optional[tuple] = None
        self.frame_rate: Optional[float] = None       # device rate, frames/s
        self.offset = np.zeros(3)
        # counters
        self.frames = 0
        self.accepted = 0
        self.saturated = 0
        self.multi_axis_errors = 0
        # non-finite values or beyond the amplifier's range (corrupted)
        self.invalid = 0
        self.missing_channel = 0      # frame has fewer channels than `channels` needs
        self.last_channels = 0
        self.published = 0
        self.unconfirmed = 0          # frames the next frame did not confirm (confirm_tolerance_n)
        # state
        self._last_ns = 0
        self._y: Optional[np.ndarray] = None          # filter state (tared)
        self._y_ns = 0
        self._bin_sum = np.zeros(3)
        self._bin_n = 0
        self._bin_t0 = None
        self._tare_s = 0.0            # duration of the running tare (0 = none)
        self._tare_t0: Optional[int] = None
        self._tare_rows: list = []
        self._tare_done = threading.Event()

    @property
    def needed_channels(self) -> int:
        """Return the channels a frame must carry for the selected ones to be in it."""
        return self._need

    @staticmethod
    def _nonneg(x, what):
        x = float(x)
        if not (x >= 0 and math.isfinite(x)):
            raise ValueError(f'{what} must be a finite value >= 0 (0 = off), got {x}')
        return x

    # ------------------------------------------------------------------ settings
    def set_frame_rate(self, rate: Optional[float]) -> None:
        with self._lock:
            self.frame_rate = float(rate) if rate and rate > 0 else None

    def set_calibration(self, calibration) -> None:
        C = check_calibration(calibration)
        with self._lock:
            self.C = C

    def set_filter(self, cutoff_hz: float) -> None:
        c = self._nonneg(cutoff_hz, 'filter cutoff')
        with self._lock:
            self.cutoff_hz = c
            self._y = None

    def set_publish_rate(self, rate: float) -> None:
        r = self._nonneg(rate, 'publish_rate')
        with self._lock:
            self.publish_rate = r
            self._bin_n, self._bin_sum, self._bin_t0 = 0, np.zeros(3), None

    def set_confirm_tolerance(self, tolerance_n: float) -> None:
        t = self._nonneg(tolerance_n, 'confirm_tolerance_n')
        with self._lock:
            self.confirm_tolerance_n = t
            self._pending = None

    def reset_stream(self) -> None:
        """Forget filter, decimation and confirmation state (after a reconnect)."""
        with self._lock:
            self._y = None
            self._pending = None
            self._bin_n, self._bin_sum, self._bin_t0 = 0, np.zeros(3), None

    # ---------------------------------------------------------------------- tare
    def begin_tare(self, seconds: float) -> None:
        """
        Start averaging the forces of the next `seconds` s.

        By frame stamps, so the number of samples follows the device's actual rate.
        """
        seconds = float(seconds)
        if not (seconds > 0 and math.isfinite(seconds)):
            raise ValueError(f'tare needs a duration > 0 s, got {seconds}')
        with self._lock:
            if self._tare_s:
                raise RuntimeError('a tare is already running')
            self._tare_s, self._tare_t0, self._tare_rows = seconds, None, []
            self._tare_done.clear()

    def finish_tare(self, timeout: float):
        """
        Wait (bounded) for the duration to be covered; on success subtract the mean from then on.

        Returns (ok, offset (3,), samples used).
        """
        done = self._tare_done.wait(timeout)
        with self._lock:
            rows = self._tare_rows
            self._tare_s, self._tare_t0, self._tare_rows = 0.0, None, []
            got = sum(len(r) for r in rows)
            if not done or got == 0:
                return False, self.offset.copy(), got
            new = np.mean(np.vstack(rows), axis=0)
            if self._y is not None:                # keep the filter continuous across the step
                self._y = self._y - (new - self.offset)
            self.offset = new
            return True, new.copy(), got

    def _collect_tare(self, F, stamps) -> None:
        """Keep the rows with stamps in [t0, t0 + duration); done at the first stamp after."""
        if self._tare_t0 is None:
            self._tare_t0 = int(stamps[0])
        end = self._tare_t0 + int(self._tare_s * 1e9)
        k = int(np.searchsorted(stamps, end, side='left'))
        if k:
            self._tare_rows.append(F[:k].copy())
        if k < len(stamps):
            self._tare_done.set()

    # ------------------------------------------------------------------- process
    def process(self, frames, t_ns: int):
        """Process the frames of one read → (stamps_ns (k,), forces (k, 3)) to publish (k ≥ 0)."""
        rows = []
        sat = mae = bad = miss = 0
        get, need, drop = self._get, self._need, self.drop_saturated
        lim = self.plausible_limit_mvv
        for f in frames:
            v = f.values
            if len(v) < need:
                miss += 1
                self.last_channels = len(v)
                continue
            s = f.status
            if s & 0x02:
                mae += 1
            if s & 0x01:
                sat += 1
                if drop:
                    continue
            u = get(v)
            # `not (|x| <= lim)` is also true for NaN; ±inf exceed the limit
            if not (-lim <= u[0] <= lim and -lim <= u[1] <= lim and -lim <= u[2] <= lim):
                bad += 1
                continue
            rows.append(u)
        with self._lock:
            n_all = len(frames)
            self.frames += n_all
            self.saturated += sat
            self.multi_axis_errors += mae
            self.invalid += bad
            self.missing_channel += miss
            if frames:
                self.last_channels = len(frames[-1].values)
            k = len(rows)
            if k == 0:
                return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
            self.accepted += k
            # stamps: newest = receipt, earlier ones one frame period apart, strictly increasing
            period = int(1e9 / self.frame_rate) if self.frame_rate else 0
            stamps = t_ns - period * np.arange(k - 1, -1, -1, dtype=np.int64)
            last = self._last_ns
            if stamps[0] <= last:        # overlaps the previous read: spread evenly up to t_ns
                span = max(int(t_ns) - last, k)
                stamps = last + (span * np.arange(1, k + 1, dtype=np.int64)) // k
            self._last_ns = int(stamps[-1])
            F = np.asarray(rows, dtype=float) @ self.C.T          # F = C u
            if self.confirm_tolerance_n > 0:
                stamps, F = self._confirm(stamps, F)
                if len(F) == 0:
                    return stamps, F
            if self._tare_s and not self._tare_done.is_set():
                self._collect_tare(F, stamps)
            F = F - self.offset
            if self.cutoff_hz > 0:
                F = self._lowpass(F, stamps)
            if self.publish_rate > 0:
                stamps, F = self._decimate(F, stamps)
            self.published += len(stamps)
            return stamps, F

    def _confirm(self, stamps, F):
        """
        Keep frame j when frame j + 1's force is within confirm_tolerance_n (max norm) of it.

        The newest frame waits for the next batch.
        """
        if self._pending is not None:
            stamps = np.concatenate(([self._pending[0]], stamps))
            F = np.vstack((self._pending[1], F))
        self._pending = (int(stamps[-1]), F[-1].copy())
        ok = np.abs(F[1:] - F[:-1]).max(axis=1) <= self.confirm_tolerance_n
        self.unconfirmed += int(len(ok) - ok.sum())
        return stamps[:-1][ok], F[:-1][ok]

    def _lowpass(self, F, stamps):
        """
        Filter with a first-order low-pass y += α (x − y), α = 1 − exp(−2π f_c T).

        T = device period (or the stamp difference when the rate is unknown). Restarts after a gap
        of 5 periods.
        """
        out = np.empty_like(F)
        y, y_ns = self._y, self._y_ns
        fr = self.frame_rate
        two_pi_fc = 2.0 * math.pi * self.cutoff_hz
        a_fixed = 1.0 - math.exp(-two_pi_fc / fr) if fr else None
        gap = int(5e9 / fr) if fr else int(0.5e9)
        for j in range(len(F)):
            t = int(stamps[j])
            if y is None or t - y_ns > gap:
                y = F[j].copy()
            else:
                a = (a_fixed if a_fixed is not None
                     else 1.0 - math.exp(-two_pi_fc * (t - y_ns) * 1e-9))
                y = y + a * (F[j] - y)
            y_ns = t
            out[j] = y
        self._y, self._y_ns = y, y_ns
        return out

    def _decimate(self, F, stamps):
        """
        Average over bins of 1/publish_rate s on a fixed schedule.

        So the output rate is publish_rate on average; each output carries the stamp of its
        newest input.
        """
        period = int(1e9 / self.publish_rate)
        half_frame = int(0.5e9 / self.frame_rate) if self.frame_rate else 0
        ts, fs = [], []
        for j in range(len(F)):
            t = int(stamps[j])
            if self._bin_t0 is None:                  # _bin_t0: when the current bin closes
                self._bin_t0 = t + period - half_frame
            self._bin_sum = self._bin_sum + F[j]
            self._bin_n += 1
            if t >= self._bin_t0:
                ts.append(t)
                fs.append(self._bin_sum / self._bin_n)
                self._bin_sum, self._bin_n = np.zeros(3), 0
                self._bin_t0 += period
                if self._bin_t0 <= t:                 # after a gap: restart the schedule
                    self._bin_t0 = t + period
        return np.asarray(ts, dtype=np.int64), (np.asarray(fs) if fs else np.zeros((0, 3)))
