"""
A GSV-8 amplifier emulated on a pseudo-terminal.

The emulator owns the master side of a pty and answers the protocol on it like the device: it
streams measurement frames at the configured rate while transmission is on, answers requests
with response frames (GetValue with one measurement frame) and keeps the volatile settings
(data rate, data type, channels sent, user scale and offset, zero). Bridge signals come from
forces in N and an inverse calibration (u = C⁻¹ F, F = C u as in the sensor's test report), from
mV/V values set directly, or from a callback of time.

It answers like a device as far as ME's own library (gsv86lib) shows one: ME's error codes
(0x00 OK, 0x01 OK with parameters changed when `answer_changed`, 0x40 unknown command, 0x5B wrong
number of parameters, 0x51-0x59 bad values), the device-information commands (GetInterface,
GetSerialNo, GetFirmwareVersion, GetMode, GetTXMode, GetInputType, GetLastValueError), both
interfaces (`checksum`: CRC-16 on measurement frames; a request with CRC-8 is answered with CRC-8)
and start-up modes (`data_type`, e.g. int16). Answer layouts marked INFERRED in protocol.py are
emulated as inferred there.

``unplug()`` closes the pty (a client sees the port vanish); ``replug()`` opens a new one and
points the same stable symlink at it. Everything that touches the file descriptors runs in the
emulator's own thread; public methods are thread-safe.

    emu = Gsv8Emulator(link='/tmp/gsv8', rate=1000, checksum=True)
    with emu:                       # start() … stop()
        emu.set_forces([0.5, 0, 0])
        ...                         # open emu.path with pyserial

``prb gsv8-emulator --help`` runs one for a manual session.
"""
from __future__ import annotations

import collections
import errno
import math
import os
import select
import struct
import sys
import threading
import time
import tty
from typing import Callable, Optional, Sequence

import numpy as np

from prb_estimator.core.gsv8 import protocol as gsv8

# request payload lengths (bytes) per command: a different length is answered with 0x5B
_PAYLOAD_LEN = {
    gsv8.CMD_GET_INTERFACE: 1, gsv8.CMD_SET_ZERO: 1, gsv8.CMD_READ_USER_SCALE: 1,
    gsv8.CMD_WRITE_USER_SCALE: 5, gsv8.CMD_GET_SERIAL_NO: 0, gsv8.CMD_STOP_TRANSMISSION: 0,
    gsv8.CMD_START_TRANSMISSION: 0, gsv8.CMD_GET_MODE: 0, gsv8.CMD_SET_MODE: 4,
    gsv8.CMD_GET_FIRMWARE_VERSION: 0, gsv8.CMD_GET_VALUE: 0, gsv8.CMD_GET_LAST_VALUE_ERROR: 0,
    gsv8.CMD_GET_LAST_PROTOCOL_ERROR: 1, gsv8.CMD_SET_TX_MAPPING: 3, gsv8.CMD_GET_TX_MODE: 1,
    gsv8.CMD_SET_TX_MODE: 3, gsv8.CMD_READ_DATA_RATE: 0, gsv8.CMD_WRITE_DATA_RATE: 4,
    gsv8.CMD_READ_USER_OFFSET: 1, gsv8.CMD_WRITE_USER_OFFSET: 5,
    gsv8.CMD_GET_INPUT_TYPE: 2, gsv8.CMD_SET_INPUT_TYPE: 2,
}

_OUT_LIMIT = 64 * 1024          # bytes queued for the pty before frames are dropped
# a late stream catches up at most this much, older frames are dropped
_MAX_BURST_S = 0.1


def default_calibration() -> np.ndarray:
    """
    Return an example K3D40 (10 N) calibration matrix, N per mV/V.

    ~16.5 diagonal, off-diagonals of a few percent.
    """
    return np.array([[16.52, 0.21, -0.34],
                     [-0.18, 16.47, 0.27],
                     [0.41, -0.15, 16.58]])


class Gsv8Emulator:
    """GSV-8 emulator on a pty. Parameters mirror the device settings; see the module docstring."""

    def __init__(self, *, channels: int = 8, data_type: int = gsv8.FLOAT32, checksum: bool = False,
                 rate: float = 10.0, input_range: Optional[float] = None,
                 calibration: Optional[Sequence] = None, force_channels: Sequence[int] = (1, 2, 3),
                 mvv_source: Optional[Callable[[float], Sequence[float]]] = None,
                 noise_mvv: float = 0.0, seed: Optional[int] = None, streaming: bool = True,
                 link: Optional[str] = None, path_file: Optional[str] = None,
                 response_checksum: Optional[bool] = None, serial_no: int = 21230042,
                 firmware: tuple = (1, 62), input_type: int = gsv8.INPUT_BRIDGE_5V,
                 answer_changed: bool = False, matrix_active: bool = False):
        if data_type not in gsv8.VALUE_SIZE:
            raise ValueError('data_type must be 1 (int16), 2 (int24) or 3 (float32), '
                             f'got {data_type!r}')
        if input_type not in gsv8.BRIDGE_INPUT_RANGE_MVV:
            raise ValueError('input_type must be a bridge type '
                             f'{sorted(gsv8.BRIDGE_INPUT_RANGE_MVV)}, got {input_type!r}')
        if not 1 <= int(channels) <= gsv8.MAX_CHANNELS:
            raise ValueError(f'channels must be 1..{gsv8.MAX_CHANNELS}, got {channels}')
        if not 0 < float(rate) <= gsv8.MAX_RATE[data_type]:
            raise ValueError(f'rate must be in (0, {gsv8.MAX_RATE[data_type]:g}] Hz for this '
                             f'data type, got {rate}')
        C = (default_calibration() if calibration is None
             else np.asarray(calibration, float).reshape(3, 3))
        if not np.all(np.isfinite(C)) or abs(np.linalg.det(C)) < 1e-12:
            raise ValueError('calibration must be a finite, invertible 3×3 matrix (N per mV/V)')
        fch = [int(c) for c in force_channels]
        if len(fch) != 3 or len(set(fch)) != 3 \
                or not all(1 <= c <= gsv8.MAX_CHANNELS for c in fch):
            raise ValueError('force_channels must be three distinct channels in 1..8, '
                             f'got {force_channels!r}')
        self._lock = threading.RLock()
        self.channels = int(channels)
        self.data_type = int(data_type)
        self.checksum = bool(checksum)
        self.rate = float(rate)
        # input range per channel (mV/V), from the input type unless given
        self.input_types = [int(input_type)] * gsv8.MAX_CHANNELS
        self.input_range = (float(input_range) if input_range is not None
                            else gsv8.BRIDGE_INPUT_RANGE_MVV[input_type])
        self._ranges = np.full(gsv8.MAX_CHANNELS, self.input_range)
        self.serial_no = int(serial_no)
        self.firmware = tuple(int(x) for x in firmware)
        self.answer_changed = bool(answer_changed)      # successful writes answer 0x01, not 0x00
        self.mode_flags = gsv8.MODE_MATRIX_ACTIVE if matrix_active else 0
        self.stream_rate_factor = 1.0  # streams at rate × this (a misreporting device)
        self.response_checksum = response_checksum
        self.streaming = bool(streaming)
        self.calibration = C
        self._cinv = np.linalg.inv(C)
        self.force_channels = fch
        self.user_scale = self._ranges.tolist()                  # float32 output in mV/V
        self.user_offset = [0.0] * gsv8.MAX_CHANNELS
        self.zero = np.zeros(gsv8.MAX_CHANNELS)                     # SetZero, subtracted in mV/V
        self._mvv = np.zeros(gsv8.MAX_CHANNELS)
        self.mvv_source = mvv_source
        self.noise_mvv = float(noise_mvv)
        self.multi_axis_error = False
        self._rng = np.random.default_rng(seed)
        self.link = os.path.abspath(link) if link else None
        self.path_file = path_file
        # runtime
        self._master: Optional[int] = None
        self._slave: Optional[int] = None
        self.slave_path: Optional[str] = None
        self._parser = gsv8.StreamParser(kinds=(gsv8.REQUEST,))
        self._out = bytearray()
        self._ctl = collections.deque()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._thread: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._stream_t0 = self._t0
        self._stream_sent = 0
        # counters
        self.frames_sent = 0
        self.frames_dropped = 0
        self.requests = collections.Counter()   # command name -> count
        self.plug_count = 0
        self.errors = collections.Counter()       # unexpected exceptions in the emulator thread
        self.refuse_commands: set = set()       # command numbers answered with `refuse_code`
        self.refuse_code = gsv8.ERR_PAR
        self._inject = bytearray()
        self._value_error_sat = 0  # channels saturated since the last GetLastValueError
        self._power_on = self._volatile()

    def _volatile(self) -> dict:
        return dict(channels=self.channels, data_type=self.data_type, rate=self.rate,
                    streaming=self.streaming, user_scale=list(self.user_scale),
                    user_offset=list(self.user_offset), input_types=list(self.input_types),
                    _ranges=self._ranges.tolist())

    # ------------------------------------------------------------------ public, thread-safe
    @property
    def path(self) -> Optional[str]:
        """Return the port a client should open: the stable symlink if set, else the pty slave."""
        return self.link or self.slave_path

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def set_forces(self, force_n: Sequence[float]) -> None:
        """Set the bridge signals for forces F (N) on the sensor: u = C⁻¹ F on its channels."""
        f = np.asarray(force_n, float).reshape(3)
        u = self._cinv @ f
        with self._lock:
            for c, v in zip(self.force_channels, u):
                self._mvv[c - 1] = v

    def set_mvv(self, values: Sequence[float]) -> None:
        """Set bridge signals in mV/V, channel 1 first (up to 8 values; the rest stay)."""
        v = np.asarray(values, float).ravel()
        with self._lock:
            self._mvv[:v.size] = v[:gsv8.MAX_CHANNELS]

    def set_stream_rate_factor(self, factor: float) -> None:
        """
        Stream at `factor` × the data rate the device reports (a device misreporting its rate).

        Restarts the streaming schedule.
        """
        if not float(factor) > 0:
            raise ValueError(f'stream rate factor must be > 0, got {factor}')
        with self._lock:
            self.stream_rate_factor = float(factor)
            self._stream_t0, self._stream_sent = time.monotonic(), 0
        self._wake()

    def inject(self, data: bytes) -> None:
        """Put raw bytes into the stream (line noise, broken frames) for tests."""
        with self._lock:
            self._inject += bytes(data)
        self._wake()

    def expected_mvv(self) -> np.ndarray:
        """Return the noise-free values (mV/V) a float32 frame would carry now, all 8 channels."""
        with self._lock:
            return self._output_mvv(self._source_mvv(time.monotonic() - self._t0))

    def start(self) -> 'Gsv8Emulator':
        if self._thread is not None:
            return self
        self._stop.clear()
        self._plug()
        self._thread = threading.Thread(target=self._run, name='gsv8-emulator', daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._unplug()

    def unplug(self, timeout: float = 2.0) -> None:
        """Close the pty and remove the symlink, as if the USB cable were pulled."""
        self._control('unplug', timeout)

    def replug(self, timeout: float = 2.0, *, power_cycle: bool = True) -> None:
        """
        Open a new pty and point the symlink at it.

        With `power_cycle` (a USB-powered device loses power when unplugged) the volatile settings
        return to their power-on values (those given to the constructor); the zero (non-volatile)
        is kept.
        """
        if power_cycle:
            with self._lock:
                for k, v in self._power_on.items():
                    setattr(self, k, list(v) if isinstance(v, list) else v)
                self._ranges = np.asarray(self._ranges, float)
        self._control('replug', timeout)

    def close(self) -> None:
        self.stop()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
        return False

    # ----------------------------------------------------------------------- pty handling
    def _control(self, what: str, timeout: float) -> None:
        if self._thread is None:          # not running: act directly
            self._unplug() if what == 'unplug' else self._plug()
            return
        done = threading.Event()
        self._ctl.append((what, done))
        self._wake()
        if not done.wait(timeout):
            raise TimeoutError(f'emulator did not {what} within {timeout} s')

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b'x')
        except OSError:
            pass

    def _plug(self) -> None:
        if self._master is not None:
            return
        master, slave = os.openpty()
        tty.setraw(slave)                 # binary link: no echo, no CR/LF translation
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.slave_path = os.ttyname(slave)
        self._parser.reset()
        self._out.clear()
        self._stream_t0, self._stream_sent = time.monotonic(), 0
        self.plug_count += 1
        if self.link:
            tmp = f'{self.link}.tmp{os.getpid()}'
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.symlink(self.slave_path, tmp)
            os.replace(tmp, self.link)
        if self.path_file:
            with open(self.path_file + '.tmp', 'w') as f:
                f.write(self.path + '\n')
            os.replace(self.path_file + '.tmp', self.path_file)

    def _unplug(self) -> None:
        if self.link:
            try:
                if os.path.islink(self.link) and os.readlink(self.link) == self.slave_path:
                    os.unlink(self.link)
            except OSError:
                pass
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        self._out.clear()

    # ------------------------------------------------------------------------ main loop
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._step()
            except Exception as exc:              # keep emulating; report once per kind
                key = type(exc).__name__
                if key not in self.errors:
                    print(f'[gsv8 emulator] {key}: {exc}', file=sys.stderr)
                self.errors[key] += 1
                time.sleep(0.01)

    def _step(self) -> None:
        """Run one turn of the loop: control requests, commands, streaming, output."""
        while self._ctl:
            what, done = self._ctl.popleft()
            self._unplug() if what == 'unplug' else self._plug()
            done.set()
        fd = self._master
        rl = [self._wake_r]
        wl = []
        timeout = 0.2
        if fd is not None:
            rl.append(fd)
            if self._out:
                wl.append(fd)
            with self._lock:
                if self.streaming:
                    nxt = self._stream_t0 + ((self._stream_sent + 1)
                                             / (self.rate * self.stream_rate_factor))
                    timeout = min(timeout, max(0.0, nxt - time.monotonic()))
        try:
            r, w, _ = select.select(rl, wl, [], timeout)
        except (OSError, ValueError):
            return
        if self._wake_r in r:
            try:
                os.read(self._wake_r, 4096)
            except OSError:
                pass
        if fd is None or self._master != fd:
            return
        if fd in r:
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                data = b''
            except OSError:
                data = b''
            if data:
                for req in self._parser.feed(data):
                    self._handle(req)
        self._stream()
        with self._lock:
            if self._inject:
                self._queue(bytes(self._inject))
                self._inject.clear()
        self._flush()

    def _flush(self) -> None:
        if not self._out or self._master is None:
            return
        try:
            n = os.write(self._master, self._out)
            del self._out[:n]
        except BlockingIOError:
            pass
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EIO):
                raise

    def _queue(self, data: bytes) -> bool:
        if len(self._out) + len(data) > _OUT_LIMIT:
            return False
        self._out += data
        return True

    def _stream(self) -> None:
        with self._lock:
            if not self.streaming:
                return
            now = time.monotonic()
            rate = self.rate * self.stream_rate_factor
            due = int((now - self._stream_t0) * rate) - self._stream_sent
            if due <= 0:
                return
            cap = max(1, int(_MAX_BURST_S * rate))
            if due > cap:                       # fell behind (e.g. no reader): drop the oldest
                self.frames_dropped += due - cap
                self._stream_sent += due - cap
                due = cap
            t_first = self._stream_t0 + (self._stream_sent + 1) / rate - self._t0
            frames = [self._frame(t_first + k / rate) for k in range(due)]
            self._stream_sent += due
        data = b''.join(frames)
        if self._queue(data):
            self.frames_sent += due
        else:
            self.frames_dropped += due

    # --------------------------------------------------------------------- signal model
    def _source_mvv(self, t: float) -> np.ndarray:
        if self.mvv_source is not None:
            v = np.zeros(gsv8.MAX_CHANNELS)
            s = np.asarray(self.mvv_source(t), float).ravel()[:gsv8.MAX_CHANNELS]
            v[:s.size] = s
            return v
        return self._mvv.copy()

    def _output_mvv(self, u: np.ndarray) -> np.ndarray:
        """Return what a float32 frame carries: normalised raw × UserScale + UserOffset."""
        fs = gsv8.INT_FULL_SCALE * self._ranges
        x = np.clip(u - self.zero, -fs, fs) / self._ranges
        return x * np.asarray(self.user_scale) + np.asarray(self.user_offset)

    def _frame(self, t: float) -> bytes:
        u = self._source_mvv(t)
        if self.noise_mvv > 0:
            u = u + self._rng.normal(0.0, self.noise_mvv, u.shape)
        u = u - self.zero
        n = self.channels
        fs = gsv8.INT_FULL_SCALE * self._ranges
        over = np.abs(u) > fs
        self._value_error_sat |= int(sum(1 << c for c in range(n) if over[c]))
        saturated = bool(np.any(over[:n]))
        u = np.clip(u, -fs, fs)
        if self.data_type == gsv8.FLOAT32:
            vals = (u / self._ranges * np.asarray(self.user_scale)
                    + np.asarray(self.user_offset))[:n]
        else:
            vals = u[:n]
        return gsv8.encode_measurement(vals.tolist(), self.data_type, checksum=self.checksum,
                                       saturated=saturated,
                                       multi_axis_error=self.multi_axis_error,
                                       input_range=self._ranges[:n].tolist())

    # ------------------------------------------------------------------------ commands
    def _respond(self, req: gsv8.RequestFrame, error: int = gsv8.ERR_OK,
                 payload: bytes = b'') -> None:
        # INFERRED: a request with CRC-8 is answered with CRC-8 (unless response_checksum says)
        crc = req.checksum if self.response_checksum is None else self.response_checksum
        self._queue(gsv8.encode_response(error, payload, checksum=crc))

    def _done(self, req: gsv8.RequestFrame, changed: bool = False) -> None:
        """
        Answer a successful write.

        0x01 when the device changed parameters on its own (or always, with `answer_changed`), else
        0x00.
        """
        self._respond(req,
                      gsv8.ERR_OK_CHANGED if (changed or self.answer_changed) else gsv8.ERR_OK)

    def _handle(self, req: gsv8.RequestFrame) -> None:
        self.requests[req.name] += 1
        c, pl = req.command, req.payload
        with self._lock:
            if c not in _PAYLOAD_LEN:
                return self._respond(req, gsv8.ERR_CMD_NOTKNOWN)
            if len(pl) != _PAYLOAD_LEN[c]:
                return self._respond(req, gsv8.ERR_WRONG_PAR_NUM)
            if c in self.refuse_commands:
                return self._respond(req, self.refuse_code)
            return self._command(req, c, pl)

    def _command(self, req: gsv8.RequestFrame, c: int, pl: bytes) -> None:
        if c == gsv8.CMD_STOP_TRANSMISSION:
            self.streaming = False
            self._out.clear()             # the device stops at once; nothing stale follows
            return self._respond(req)
        if c == gsv8.CMD_START_TRANSMISSION:
            if not self.streaming:
                self.streaming = True
                self._stream_t0, self._stream_sent = time.monotonic(), 0
            return self._respond(req)
        if c == gsv8.CMD_GET_VALUE:
            self._queue(self._frame(time.monotonic() - self._t0))
            return None
        if c == gsv8.CMD_READ_DATA_RATE:
            return self._respond(req, gsv8.ERR_OK, struct.pack('>f', self.rate))
        if c == gsv8.CMD_WRITE_DATA_RATE:
            r = struct.unpack('>f', pl)[0]
            if not r > 0:                                     # also NaN
                return self._respond(req, gsv8.ERR_PAR_ABSSMALL)
            if r > gsv8.MAX_RATE[self.data_type]:
                return self._respond(req, gsv8.ERR_PAR_ABSBIG)
            self.rate = float(r)
            self._stream_t0, self._stream_sent = time.monotonic(), 0
            return self._done(req)
        if c in (gsv8.CMD_READ_USER_SCALE, gsv8.CMD_READ_USER_OFFSET):
            if not 1 <= pl[0] <= gsv8.MAX_CHANNELS:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            arr = self.user_scale if c == gsv8.CMD_READ_USER_SCALE else self.user_offset
            return self._respond(req, gsv8.ERR_OK, struct.pack('>f', arr[pl[0] - 1]))
        if c in (gsv8.CMD_WRITE_USER_SCALE, gsv8.CMD_WRITE_USER_OFFSET):
            ch, v = pl[0], struct.unpack('>f', pl[1:])[0]
            if not 1 <= ch <= gsv8.MAX_CHANNELS:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            if not math.isfinite(v):
                return self._respond(req, gsv8.ERR_PAR_DAT)
            arr = self.user_scale if c == gsv8.CMD_WRITE_USER_SCALE else self.user_offset
            arr[ch - 1] = float(v)
            return self._done(req)
        if c == gsv8.CMD_SET_ZERO:
            ch = pl[0]
            if ch > gsv8.MAX_CHANNELS:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            u = self._source_mvv(time.monotonic() - self._t0)
            for i in (range(gsv8.MAX_CHANNELS) if ch == 0 else [ch - 1]):
                self.zero[i] = u[i]
            return self._done(req)
        if c == gsv8.CMD_SET_TX_MODE:
            index, value = gsv8.decode_index_value(pl)
            if index != gsv8.TX_MODE_INDEX_DATA_TYPE:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            if value == gsv8.TX_MODE_INT32:                      # no serial frame type for it
                return self._respond(req, gsv8.ERR_PAR_NOTIMPL)
            if value not in gsv8.TX_MODE_DATA_TYPE:
                return self._respond(req, gsv8.ERR_PAR_DAT)
            self.data_type = gsv8.TX_MODE_DATA_TYPE[value]
            # the rate must come down: "changed"
            changed = self.rate > gsv8.MAX_RATE[self.data_type]
            self.rate = min(self.rate, gsv8.MAX_RATE[self.data_type])
            return self._done(req, changed)
        if c == gsv8.CMD_GET_TX_MODE:
            if pl[0] != gsv8.TX_MODE_INDEX_DATA_TYPE:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            return self._respond(req, gsv8.ERR_OK,
                                 struct.pack('>H', gsv8.TX_MODE_CODES[self.data_type]))
        if c == gsv8.CMD_SET_TX_MAPPING:
            index, value = gsv8.decode_index_value(pl)
            if index != gsv8.TX_MAPPING_INDEX_COUNT:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            if not 2 <= value <= gsv8.MAX_CHANNELS:
                return self._respond(req,
                                     gsv8.ERR_PAR_ABSBIG
                                     if value > gsv8.MAX_CHANNELS else gsv8.ERR_PAR_ABSSMALL)
            self.channels = int(value)
            return self._done(req)
        if c == gsv8.CMD_GET_INTERFACE:
            if pl[0] != 0:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            info = gsv8.InterfaceInfo(gsv8.MODEL_GSV8, self.channels, self.streaming,
                                      self.data_type, False, False, 0)
            return self._respond(req, gsv8.ERR_OK, gsv8.encode_interface(info))
        if c == gsv8.CMD_GET_SERIAL_NO:
            return self._respond(req, gsv8.ERR_OK, struct.pack('>I', self.serial_no))
        if c == gsv8.CMD_GET_FIRMWARE_VERSION:
            return self._respond(req, gsv8.ERR_OK, struct.pack('>HH', *self.firmware))
        if c == gsv8.CMD_GET_MODE:
            return self._respond(req, gsv8.ERR_OK, struct.pack('>I', self.mode_flags))
        if c == gsv8.CMD_SET_MODE:
            self.mode_flags = struct.unpack('>I', pl)[0]
            return self._done(req)
        if c == gsv8.CMD_GET_INPUT_TYPE:
            ch, index = pl[0], pl[1]
            if not 1 <= ch <= gsv8.MAX_CHANNELS:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            t = self.input_types[ch - 1] if index == gsv8.INPUT_TYPE_CURRENT else index
            if t not in gsv8.INPUT_TYPE_NAMES:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            if t not in gsv8.BRIDGE_INPUT_RANGE_MVV:            # this emulated model: bridges only
                return self._respond(req, gsv8.ERR_PAR_NOTIMPL)
            code = int(round(gsv8.BRIDGE_INPUT_RANGE_MVV[t] / gsv8.INPUT_RANGE_UNIT))
            return self._respond(req, gsv8.ERR_OK, bytes((t,)) + struct.pack('>I', code))
        if c == gsv8.CMD_SET_INPUT_TYPE:
            ch, t = pl[0], pl[1]
            if ch > gsv8.MAX_CHANNELS:
                return self._respond(req, gsv8.ERR_PAR_ADR)
            if t not in gsv8.INPUT_TYPE_NAMES:
                return self._respond(req, gsv8.ERR_PAR_DAT)
            if t not in gsv8.BRIDGE_INPUT_RANGE_MVV:
                return self._respond(req, gsv8.ERR_PAR_NOTIMPL)
            for i in (range(gsv8.MAX_CHANNELS) if ch == 0 else [ch - 1]):
                self.input_types[i] = t
                self._ranges[i] = gsv8.BRIDGE_INPUT_RANGE_MVV[t]
                # INFERRED: the scale follows, output stays mV/V
                self.user_scale[i] = self._ranges[i]
            return self._done(req)
        if c == gsv8.CMD_GET_LAST_VALUE_ERROR:
            sat, self._value_error_sat = self._value_error_sat, 0
            return self._respond(req, gsv8.ERR_OK, bytes((sat & 0xFF, 0)))
        # GetLastProtokollError: not emulated
        return self._respond(req, gsv8.ERR_CMD_NOTIMPL)
