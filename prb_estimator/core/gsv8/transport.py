"""
Serial transport for a GSV-8 on pyserial: connect, configure what was asked, stream, reconnect.

One reader thread owns the port. It opens the port (``_open_port``), stops streaming, drains and
flushes, reads the device's identity (serial number, firmware, interface, mode, TX mode, input
types: ``DeviceIdentity``), reads the data rate, changes only the settings a caller asked for and
that differ from what the device reports (read back first, verified after writing), starts
streaming and then blocks in ``read()`` with a timeout (no busy polling). When the port vanishes,
errors, or goes silent for ``data_timeout`` s, it closes the port (``_close_port``) and tries
again every ``reconnect_interval`` s until stopped. Every wait has a timeout.

Answers 0x00 and 0x01 ("OK, parameters changed") are both success. A device whose mode cannot
produce the configured data (a parameter refused with a permanent error code, the amplifier's
own matrix on, too few channels sent) is not retried: the transport enters FAILED with a
message saying what to change, and stays there until stopped.

Callbacks run in the reader thread: ``on_frames(frames, t_receipt)`` with the list of
MeasurementFrame of one read (t_receipt = time.time() right after the read returned) and
``on_state(state, message)`` on every connection state change.
"""
from __future__ import annotations

import logging
import os
import select
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import serial

from prb_estimator.core.gsv8 import protocol as gsv8

log = logging.getLogger(__name__)

# connection states
STOPPED, CONNECTING, CONFIGURING, STREAMING, DISCONNECTED, FAILED = (
    'stopped', 'connecting', 'configuring', 'streaming', 'disconnected', 'failed')

# error codes that will not change on a retry (the command or its parameter is wrong for this
# device); others (busy, buffer full, frame error, parameter timeout) may pass next time
TRANSIENT_ERRORS = frozenset((gsv8.ERR_FRAME_ERROR, gsv8.ERR_PAR_TIMEOUT, 0x91, 0x92, 0x99))


@dataclass
class DeviceConfig:
    """Settings to enforce on connect; 0 / None / empty = leave the device as it is."""

    data_rate: float = 0.0                      # frames/s
    data_type: int = 0                          # protocol.INT16 / INT24 / FLOAT32
    tx_channels: int = 0                        # number of channels sent (2..8)
    user_scale: dict = field(default_factory=dict)    # channel (1..8) -> scale
    user_offset: dict = field(default_factory=dict)   # channel (1..8) -> offset
    # channels (1..8) the caller reads: identity, checks
    channels: tuple = ()

    def validate(self) -> None:
        if self.data_rate < 0:
            raise ValueError(f'data_rate must be >= 0 (0 = leave), got {self.data_rate}')
        if self.data_type not in (0,) + tuple(gsv8.VALUE_SIZE):
            raise ValueError(f'data_type must be 0 (leave), 1, 2 or 3, got {self.data_type}')
        if self.data_type and self.data_rate > gsv8.MAX_RATE[self.data_type]:
            raise ValueError(f'data_rate {self.data_rate:g} exceeds the '
                             f'{gsv8.DATA_TYPE_NAMES[self.data_type]} maximum of '
                             f'{gsv8.MAX_RATE[self.data_type]:g} frames/s')
        if self.tx_channels and not 2 <= self.tx_channels <= gsv8.MAX_CHANNELS:
            raise ValueError(f'tx_channels must be 0 (leave) or 2..8, got {self.tx_channels}')
        for name, d in (('user_scale', self.user_scale), ('user_offset', self.user_offset)):
            for ch in d:
                if not 1 <= int(ch) <= gsv8.MAX_CHANNELS:
                    raise ValueError(f'{name}: channel {ch} is not in 1..8')


@dataclass
class DeviceIdentity:
    """What the device says about itself at connect; None = did not answer (older firmware)."""

    serial_no: Optional[str] = None
    firmware: Optional[str] = None
    interface: Optional[gsv8.InterfaceInfo] = None
    mode_flags: Optional[int] = None
    tx_data_type: Optional[int] = None          # GetTXMode index 1, as a data type
    input_types: dict = field(default_factory=dict)   # channel -> gsv8.InputTypeInfo
    # channel -> UserScale (float32 = norm × scale + offset)
    user_scale: dict = field(default_factory=dict)
    user_offset: dict = field(default_factory=dict)   # channel -> UserOffset

    def not_mvv(self) -> dict:
        """
        Return the channels whose float32 output is not mV/V.

        UserScale ≠ the input range or UserOffset ≠ 0 (channel -> (scale, offset, range)); needs
        the input type to know the range.
        """
        out = {}
        for ch, t in self.input_types.items():
            sc, off = self.user_scale.get(ch), self.user_offset.get(ch)
            if sc is None or off is None:
                continue
            if not _close(sc, t.range_mvv, 1e-3) or abs(off) > 1e-6 * t.range_mvv:
                out[ch] = (sc, off, t.range_mvv)
        return out

    @property
    def matrix_active(self) -> bool:
        return bool(self.mode_flags is not None and self.mode_flags & gsv8.MODE_MATRIX_ACTIVE)

    def summary(self) -> str:
        it = self.interface
        parts = [f'serial {self.serial_no or "unknown"}', f'firmware {self.firmware or "unknown"}',
                 f'{it.model_name}, {it.frame_objects} channels sent'
                 if it else 'interface unknown',
                 f'TX mode {gsv8.DATA_TYPE_NAMES.get(self.tx_data_type, "unknown")}']
        if self.mode_flags is not None:
            parts.append(f'mode 0x{self.mode_flags:08X}'
                         + (' (six-axis matrix on)' if self.matrix_active else ''))
        if self.input_types:
            parts.append('inputs ' + ', '.join(f'ch{c}: {t.name} {t.range_mvv:g} mV/V'
                                               for c, t in sorted(self.input_types.items())))
        return '; '.join(parts)


class TransportStats:
    """Counters for diagnostics (cumulative since construction)."""

    def __init__(self):
        self.connects = 0            # successful connections (first one included)
        self.disconnects = 0         # connections lost after streaming
        self.open_failures = 0
        self.setup_failures = 0
        self.command_timeouts = 0
        self.command_errors = 0      # responses with an error code
        self.changed_answers = 0     # 0x01 "OK, parameters changed" answers
        self.config_writes = 0       # settings actually written
        self.stale_timeouts = 0      # no data for data_timeout while streaming
        self.chunks = 0
        self.bytes = 0
        self.other_frames = 0        # responses/requests seen while streaming
        self.callback_errors = 0
        self.last_error = ''
        self.last_connect_time = 0.0     # time.monotonic()
        self.last_disconnect_time = 0.0


class SetupError(RuntimeError):
    """The device did not accept the configuration (may pass on a retry)."""


class DeviceRefused(SetupError):
    """The device cannot produce the configured data: retrying will not help."""


class Gsv8Transport:
    """GSV-8 on a serial port (see the module docstring)."""

    def __init__(self, port: str, *, on_frames: Optional[Callable] = None,
                 on_state: Optional[Callable] = None, config: Optional[DeviceConfig] = None,
                 baudrate: int = 115200, input_range: float = gsv8.DEFAULT_INPUT_RANGE,
                 read_timeout: float = 0.1, command_timeout: float = 0.3,
                 reconnect_interval: float = 0.2, data_timeout: float = 1.0,
                 request_checksum: bool = False):
        self.port = port
        self.on_frames = on_frames
        self.on_state = on_state
        self.config = config or DeviceConfig()
        self.config.validate()
        self.baudrate = int(baudrate)
        self.read_timeout = float(read_timeout)
        self.command_timeout = float(command_timeout)
        self.reconnect_interval = float(reconnect_interval)
        self.data_timeout = float(data_timeout)
        self.request_checksum = bool(request_checksum)
        # the device sends no requests: do not look for them in its stream
        self.parser = gsv8.StreamParser(input_range, kinds=(gsv8.MEASUREMENT, gsv8.RESPONSE))
        self.stats = TransportStats()
        self.state = STOPPED
        self.state_message = ''
        self.device_rate: Optional[float] = None     # read from the device on connect
        self.device_data_type: Optional[int] = None  # seen in the stream
        self.device_channels: Optional[int] = None
        self.identity = DeviceIdentity()
        self.rate_adjusted: Optional[tuple] = None  # (asked, got) when the device changed the rate
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._ser: Optional[serial.Serial] = None

    # ----------------------------------------------------------------------- lifecycle
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f'gsv8 {self.port}', daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        ser = self._ser
        if ser is not None:
            try:
                ser.cancel_read()
            except Exception:
                pass
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        if self.state != FAILED:
            self._set_state(STOPPED, 'stopped')

    @property
    def connected(self) -> bool:
        return self.state == STREAMING

    def _set_state(self, state: str, message: str = '') -> None:
        changed = state != self.state or message != self.state_message
        self.state, self.state_message = state, message
        if changed and self.on_state is not None:
            try:
                self.on_state(state, message)
            except Exception:
                log.exception('on_state callback failed')

    # ------------------------------------------------------------------------- thread
    def _run(self) -> None:
        while not self._stop.is_set():
            if self.state != DISCONNECTED:     # while disconnected, stay so until the port opens
                self._set_state(CONNECTING, f'opening {self.port}')
            try:
                ser = self._open_port()
            except (serial.SerialException, OSError, ValueError) as exc:
                self.stats.open_failures += 1
                self.stats.last_error = f'cannot open {self.port}: {exc}'
                self._set_state(DISCONNECTED, self.stats.last_error)
                self._stop.wait(self.reconnect_interval)
                continue
            self._ser = ser
            streamed = False
            try:
                self._set_state(CONFIGURING, f'configuring device on {self.port}')
                self._setup(ser)
                self.stats.connects += 1
                self.stats.last_connect_time = time.monotonic()
                streamed = True
                self._set_state(STREAMING, f'streaming from {self.port}')
                self._read_loop(ser)
            except DeviceRefused as exc:
                self.stats.setup_failures += 1
                self.stats.last_error = str(exc)
                self._close_port(ser)
                log.error('GSV-8 on %s: %s', self.port, exc)
                self._set_state(FAILED, str(exc))
                break                             # not retried: the configuration must change
            except (serial.SerialException, OSError, TypeError, SetupError) as exc:
                # pyserial may raise TypeError when the fd vanishes under a read
                self.stats.last_error = f'{type(exc).__name__}: {exc}'
                if isinstance(exc, SetupError):
                    self.stats.setup_failures += 1
            finally:
                self._close_port(ser)
            if self._stop.is_set():
                break
            if streamed:
                self.stats.disconnects += 1
                self.stats.last_disconnect_time = time.monotonic()
            self._set_state(DISCONNECTED, f'{self.port}: {self.stats.last_error}')
            self._stop.wait(self.reconnect_interval)

    def _open_port(self) -> serial.Serial:
        """Open the serial port (the lifecycle 'configure' step)."""
        return serial.Serial(self.port, self.baudrate, timeout=self.read_timeout,
                             write_timeout=self.command_timeout, exclusive=True)

    def _close_port(self, ser: Optional[serial.Serial]) -> None:
        """Close the port (idempotent; the lifecycle 'cleanup' step)."""
        self._ser = None
        if ser is not None:
            try:
                ser.close()
            except Exception:
                pass

    def _read_loop(self, ser: serial.Serial) -> None:
        parser = self.parser
        st = self.stats
        on_frames = self.on_frames
        last_data = time.monotonic()
        # silence limit: data_timeout, but at least five frame periods of a slow device
        silence = max(self.data_timeout, 5.0 / self.device_rate if self.device_rate else 0.0)
        read = self._reader(ser)
        while not self._stop.is_set():
            data = read()                          # blocks until data or read_timeout
            now = time.monotonic()
            if not data:
                if now - last_data > silence:
                    st.stale_timeouts += 1
                    raise serial.SerialException(f'no data for {silence:g} s')
                continue
            t_receipt = time.time()
            last_data = now
            st.chunks += 1
            st.bytes += len(data)
            frames = parser.feed(data)
            if not frames:
                continue
            meas = [f for f in frames if type(f) is gsv8.MeasurementFrame]
            if len(meas) != len(frames):
                st.other_frames += len(frames) - len(meas)
            if meas:
                f0 = meas[-1]
                self.device_channels = len(f0.values)
                self.device_data_type = f0.data_type
                if on_frames is not None:
                    try:
                        on_frames(meas, t_receipt)
                    except Exception as exc:      # a consumer bug must not kill the link
                        st.callback_errors += 1
                        if st.callback_errors == 1 or st.callback_errors % 1000 == 0:
                            log.exception('on_frames callback failed (%d times)',
                                          st.callback_errors)
                        st.last_error = f'on_frames callback: {exc!r}'

    def _reader(self, ser: serial.Serial) -> Callable[[], bytes]:
        """
        Return a function returning whatever has arrived (b'' after read_timeout without data).

        On POSIX it waits in select() on the port's descriptor and takes everything available with
        one os.read() (pyserial's read(1) + in_waiting + read(n) costs several system calls per
        wake-up, which dominates at 1 kHz). Elsewhere it falls back to pyserial. A vanished device
        raises SerialException either way.
        """
        try:
            fd = ser.fileno()
        except (AttributeError, NotImplementedError, OSError, serial.SerialException):
            fd = None
        if fd is None or not hasattr(select, 'poll'):
            def read_pyserial() -> bytes:
                data = ser.read(1)
                if data:
                    n = ser.in_waiting
                    if n:
                        data += ser.read(n)
                return data
            return read_pyserial

        poller = select.poll()
        poller.register(fd, select.POLLIN | select.POLLPRI)
        timeout_ms = max(1, int(self.read_timeout * 1000))
        hangup = select.POLLHUP | select.POLLERR | select.POLLNVAL

        def read_posix() -> bytes:
            events = poller.poll(timeout_ms)
            if not events:
                return b''
            try:
                data = os.read(fd, 65536)
            except BlockingIOError:
                return b''
            except OSError as exc:
                raise serial.SerialException(f'read failed: {exc}') from exc
            if not data:                           # readable but empty: the device is gone
                hup = ' (hang-up)' if events[0][1] & hangup else ''
                raise serial.SerialException('device reports readiness to read but returned no '
                                             f'data{hup}: device disconnected?')
            return data
        return read_posix

    # -------------------------------------------------------------------------- setup
    def _exchange(self, ser: serial.Serial, request: bytes, *, want=gsv8.ResponseFrame,
                  timeout: Optional[float] = None):
        """
        Write a request and wait (bounded) for the first frame of type `want`; None on timeout.

        Responses carry no command number, so anything still buffered (a late answer to an earlier
        request, frames in flight) is flushed first; streaming is off during setup.
        """
        ser.reset_input_buffer()
        self.parser.reset()
        ser.write(request)
        deadline = time.monotonic() + (self.command_timeout if timeout is None else timeout)
        while not self._stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                break
            ser.timeout = min(self.read_timeout, left)
            data = ser.read(1)
            if data:
                n = ser.in_waiting
                if n:
                    data += ser.read(n)
                for f in self.parser.feed(data):
                    if type(f) is want:
                        ser.timeout = self.read_timeout
                        return f
        ser.timeout = self.read_timeout
        self.stats.command_timeouts += 1
        return None

    def _drain(self, ser: serial.Serial, quiet: float = 0.03, limit: float = 0.5) -> None:
        """Read until the line has been quiet for `quiet` s (at most `limit` s), then flush."""
        t_end = time.monotonic() + limit
        ser.timeout = quiet
        while time.monotonic() < t_end and not self._stop.is_set():
            n = ser.in_waiting
            if not ser.read(max(1, n)):
                break
        ser.timeout = self.read_timeout
        ser.reset_input_buffer()
        self.parser.reset()

    def _command(self, ser, request: bytes, what: str, *, required: bool, fix: str = ''):
        """
        Send a request, wait for its answer.

        0x00 and 0x01 are success (0x01 counted and logged). A refusal of a `required` command
        raises DeviceRefused for a permanent error code (with `fix`, what to change), SetupError
        for a transient one.
        """
        r = self._exchange(ser, request)
        if r is None:
            if required:
                raise SetupError(f'no answer to {what} within {self.command_timeout:g} s')
            return None
        if r.changed:
            self.stats.changed_answers += 1
            log.info('GSV-8 on %s: %s answered 0x01 (OK, parameters changed)', self.port, what)
        if not r.ok:
            self.stats.command_errors += 1
            if required:
                msg = f'device refused {what}: error {gsv8.error_text(r.error)}'
                if r.error in TRANSIENT_ERRORS:
                    raise SetupError(msg)
                raise DeviceRefused(msg + (f'; {fix}' if fix else ''))
            return None
        return r

    def _read_payload(self, ser, request: bytes, what: str, decode):
        """Read an optional value: decoded payload, or None if unanswered, refused or malformed."""
        r = self._command(ser, request, what, required=False)
        if r is None:
            return None
        try:
            return decode(r.payload)
        except gsv8.ProtocolError as exc:
            log.warning('GSV-8 on %s: %s answer not understood: %s', self.port, what, exc)
            return None

    def _read_identity(self, ser) -> DeviceIdentity:
        crc = self.request_checksum
        rd = self._read_payload
        ident = DeviceIdentity(
            serial_no=rd(ser, gsv8.get_serial_no(checksum=crc), 'GetSerialNo',
                         gsv8.decode_serial_no),
            firmware=rd(ser, gsv8.get_firmware_version(checksum=crc), 'GetFirmwareVersion',
                        gsv8.decode_firmware_version),
            interface=rd(ser, gsv8.get_interface(checksum=crc), 'GetInterface',
                         gsv8.decode_interface),
            mode_flags=rd(ser, gsv8.get_mode(checksum=crc), 'GetMode', gsv8.decode_mode),
            tx_data_type=rd(ser, gsv8.get_tx_mode(checksum=crc), 'GetTXMode', gsv8.decode_tx_mode))
        for ch in sorted(set(int(c) for c in self.config.channels)):
            t = rd(ser, gsv8.get_input_type(ch, checksum=crc), f'GetInputType {ch}',
                   gsv8.decode_input_type)
            if t is not None:
                ident.input_types[ch] = t
            for table, req, what in ((ident.user_scale, gsv8.read_user_scale, 'ReadUserScale'),
                                     (ident.user_offset, gsv8.read_user_offset, 'ReadUserOffset')):
                v = self._read_float(ser, req(ch, checksum=crc), f'{what} {ch}')
                if v is not None:
                    table[ch] = v
        return ident

    def _read_float(self, ser, request: bytes, what: str) -> Optional[float]:
        r = self._command(ser, request, what, required=False)
        if r is None:
            return None
        try:
            return r.float_value()
        except gsv8.ProtocolError:
            return None

    def _setup(self, ser: serial.Serial) -> None:
        crc = self.request_checksum
        cfg = self.config
        ser.write(gsv8.stop_transmission(checksum=crc))
        self._drain(ser)
        ident = self.identity = self._read_identity(ser)
        if ident.matrix_active:
            raise DeviceRefused('the amplifier\'s six-axis matrix is on (GetMode): its channels '
                                'carry matrix outputs, not the bridge signals the calibration '
                                'matrix expects; switch the matrix off (SetMode) or use another '
                                'amplifier')
        self.device_rate = None
        self.rate_adjusted = None
        for _ in range(2):                       # informative only: one retry, then go on without
            self.device_rate = self._read_float(ser, gsv8.read_data_rate(checksum=crc),
                                                'ReadDataRate')
            if self.device_rate is not None:
                break
        if cfg.data_rate > 0 and not _close(self.device_rate, cfg.data_rate):
            r = self._command(ser, gsv8.write_data_rate(cfg.data_rate, checksum=crc),
                              'WriteDataRate', required=True,
                              fix='set data_rate to a rate the device supports (0 = leave)')
            self.stats.config_writes += 1
            self.device_rate = self._read_float(ser, gsv8.read_data_rate(checksum=crc),
                                                'ReadDataRate')
            if not _close(self.device_rate, cfg.data_rate):
                if not (r.changed and self.device_rate):
                    raise SetupError(f'data rate reads back as {self.device_rate} after writing '
                                     f'{cfg.data_rate:g}')
                # the device chose its nearest rate
                self.rate_adjusted = (cfg.data_rate, self.device_rate)
                log.warning('GSV-8 on %s: asked for %g frames/s, the device runs at %g '
                            '(OK, parameters changed)', self.port, cfg.data_rate, self.device_rate)
        need = max((int(c) for c in cfg.channels), default=0)
        if cfg.data_type or cfg.tx_channels or need:
            f = self._exchange(ser, gsv8.get_value(checksum=crc), want=gsv8.MeasurementFrame)
            dt_name = gsv8.DATA_TYPE_NAMES.get(cfg.data_type, '')
            if cfg.data_type and (f is None or f.data_type != cfg.data_type):
                self._command(ser, gsv8.set_tx_mode(cfg.data_type, checksum=crc),
                              f'SetTXMode {dt_name}', required=True,
                              fix=f'this device cannot send {dt_name}: set data_type to one it '
                                  'can (\'\' = leave)')
                self.stats.config_writes += 1
            if cfg.tx_channels and (f is None or f.channels != cfg.tx_channels):
                self._command(ser, gsv8.set_tx_mapping(cfg.tx_channels, checksum=crc),
                              f'SetTXmapping {cfg.tx_channels}', required=True,
                              fix='set tx_channels to a count the device supports (0 = leave)')
                self.stats.config_writes += 1
            f = self._exchange(ser, gsv8.get_value(checksum=crc), want=gsv8.MeasurementFrame)
            if f is None:
                raise SetupError('no answer to GetValue (one measurement frame)')
            if cfg.data_type and f.data_type != cfg.data_type:
                sent = gsv8.DATA_TYPE_NAMES.get(f.data_type, f.data_type)
                raise DeviceRefused(f'device sends {sent} after accepting SetTXMode {dt_name}: '
                                    'its mode cannot produce the configured data_type')
            if cfg.tx_channels and f.channels != cfg.tx_channels:
                raise DeviceRefused(f'device sends {f.channels} channels after SetTXmapping '
                                    f'{cfg.tx_channels}')
            if f.channels < need:
                raise DeviceRefused(f'device sends {f.channels} channels, channel {need} is '
                                    f'needed: set tx_channels to at least {need} or choose '
                                    f'channels within 1..{f.channels}')
            self.device_data_type, self.device_channels = f.data_type, f.channels
        for table, rd, wr, what in ((cfg.user_scale, gsv8.read_user_scale, gsv8.write_user_scale,
                                     'UserScale'),
                                    (cfg.user_offset, gsv8.read_user_offset,
                                     gsv8.write_user_offset, 'UserOffset')):
            for ch, want in sorted(table.items()):
                have = self._read_float(ser, rd(int(ch), checksum=crc), f'Read{what} {ch}')
                if _close(have, want):
                    continue
                self._command(ser, wr(int(ch), want, checksum=crc), f'Write{what} {ch}',
                              required=True)
                self.stats.config_writes += 1
                have = self._read_float(ser, rd(int(ch), checksum=crc), f'Read{what} {ch}')
                if not _close(have, want):
                    raise SetupError(f'{what} of channel {ch} reads back as {have} after '
                                     f'writing {want:g}')
        # no wait for the answer to StartTransmission: the stream itself is the proof (the
        # response frame, if any, is skipped by the read loop)
        ser.write(gsv8.start_transmission(checksum=crc))


def _close(have: Optional[float], want: float, rel: float = 1e-4) -> bool:
    """Compare within the float32 round trip tolerance."""
    if have is None:
        return False
    return abs(have - want) <= rel * max(abs(want), 1e-6)
