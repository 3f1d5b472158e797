"""
k3d40_node: K3D40 three-axis force sensor on a GSV-8 amplifier (serial/USB).

Publishes `wrench` (geometry_msgs/WrenchStamped, N, torque zero, in `frame_id`, stamped on
receipt) with F = C · u − F_tare, u the bridge signals in mV/V on `channels`; `/diagnostics`
(hardware_id = the device's serial number; connection state, device identity, frame rate against
the configured one, resyncs, CRC errors, implausible frames, saturation, reconnects). Service
`tare` (std_srvs/Trigger) averages the forces of `tare_seconds` s on the PC and subtracts them.

Frames whose selected values lie beyond the amplifier's input range (`input_range_mvv`, with a
margin) are corrupted, never published; when corrupted frames exceed `corruption_error_fraction` of
the stream, diagnostics say ERROR; without the checksum interface `confirm_tolerance_n` publishes a
frame only when the next one agrees with it. A device that cannot produce the configured data
(refuses the data type, sends too few channels, has its own matrix on) is not retried: ERROR with
what to change.

QoS of `wrench`: reliable, keep last 10. A reliable publisher matches both reliable and
best-effort subscribers (a best-effort one would silently refuse default-QoS subscribers such as
recorders and the estimator); `publish_rate` decimates the stream for slow consumers.

Serial I/O, decoding and publishing run in the transport's reader thread (no executor hop per
frame); the executor handles the service, parameters and diagnostics.

A managed (lifecycle) node (prb_estimator.ros.managed_driver): configure opens the serial port and
sets the device up (it waits for the first stream; a missing port or a refusing device fails the
transition with the reason and the node stays unconfigured); only an active node publishes
`wrench` (inactive, the amplifier keeps streaming to the PC, frames are checked and counted,
`tare` works, nothing is published); cleanup stops the reader and closes the port, so another
process can open it; configure opens it again.
"""
from __future__ import annotations

import math
import time

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from geometry_msgs.msg import WrenchStamped
from std_srvs.srv import Trigger

from msg_adapters.geometry import wrench_stamped
from msg_adapters.time import ns_to_stamp
from prb_estimator.core.diagnostics import ERROR, OK, WARN
from prb_estimator.core.gsv8 import protocol as gsv8
from prb_estimator.core.gsv8.force import ForceProcessor, check_calibration
from prb_estimator.core.gsv8.transport import (DISCONNECTED, FAILED, STREAMING, DeviceConfig,
                                               Gsv8Transport)
from prb_estimator.core.parameters.schema import ParameterError
from prb_estimator.ros.diagnostics import DiagnosticsPublisher
from prb_estimator.ros.executors import JoiningMultiThreadedExecutor
from prb_estimator.ros.managed_driver import ConfigureError, ManagedDriver
from prb_estimator.ros.node_runner import run_node
from prb_estimator.core.parameters.k3d40_node import DEFAULT_C, SCHEMA

PARAMS = SCHEMA.params


CONNECT_TIMEOUT = 10.0       # s: configure waits this long at most for the first stream


class K3d40Node(ManagedDriver):
    def __init__(self, **kw):
        super().__init__('k3d40_node', SCHEMA, **kw)
        p = self.values
        try:
            # port, channels, tx_channels: SCHEMA's checks
            C = check_calibration(p['calibration_matrix'])
            dtype_name = p['data_type'].strip().lower()
            tx = int(p['tx_channels'])
            config = DeviceConfig(data_rate=float(p['data_rate']),
                                  data_type=gsv8.DATA_TYPE_BY_NAME.get(dtype_name, 0),
                                  tx_channels=tx, channels=tuple(int(c) for c in p['channels']))
            config.validate()
            self.device_config = config
            self.proc = ForceProcessor(C, p['channels'], cutoff_hz=p['filter_cutoff_hz'],
                                       publish_rate=p['publish_rate'],
                                       drop_saturated=p['drop_saturated'],
                                       input_range_mvv=p['input_range_mvv'],
                                       confirm_tolerance_n=p['confirm_tolerance_n'])
        except ValueError as exc:
            raise ParameterError(str(exc)) from exc
        self.p = p
        self.frame_id = p['frame_id']
        self.tare_seconds = float(p['tare_seconds'])
        self.corruption_error_fraction = float(p['corruption_error_fraction'])
        self.rate_tolerance = float(p['rate_tolerance'])
        self._zero = np.zeros(3)

        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)
        self.pub = self.create_publisher(WrenchStamped, 'wrench', qos)
        self.create_service(Trigger, 'tare', self._on_tare,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.diag = DiagnosticsPublisher(self, hardware_id=f'GSV-8 at {p["port"]}',
                                         period=p['diagnostics_period'])
        self.diag.add('K3D40 force sensor', self._diagnose)
        self._diag_gc = self.create_guard_condition(self.diag.force_update)
        self.add_on_set_parameters_callback(self._on_params)

        # bookkeeping for diagnostics
        self._t_prev = time.monotonic()
        self._n_prev = 0
        self._parser_prev = (0, 0)
        self._invalid_prev = (0, 0)           # implausible, unconfirmed frames at the last report
        self._last_frame_crc = False
        self._serial_seen = None
        self._sat_prev = 0
        self._outage_start = None
        self.last_outage_s = math.nan
        self._last_reconnect = None

        self.transport = None                 # configure opens the port
        self.held_inactive = 0                # processed frames not published (node inactive)
        self.bring_up()

    # ------------------------------------------------------------------ lifecycle
    def configure_device(self) -> None:
        """Open the port and set the device up; wait for the first stream (or the reason not)."""
        p = self.p
        tr = self.transport = Gsv8Transport(
            p['port'], on_frames=self._on_frames, on_state=self._on_state,
            config=self.device_config, baudrate=p['baudrate'], input_range=p['input_range_mvv'],
            reconnect_interval=p['reconnect_interval'], data_timeout=p['data_timeout'],
            command_timeout=p['command_timeout'], request_checksum=p['request_checksum'])
        tr.start()
        deadline = time.monotonic() + CONNECT_TIMEOUT
        while tr.state != STREAMING and time.monotonic() < deadline:
            if tr.state == FAILED or (tr.state == DISCONNECTED and tr.stats.last_error):
                raise ConfigureError(tr.state_message or tr.stats.last_error)
            time.sleep(0.01)
        if tr.state != STREAMING:
            raise ConfigureError(f'no stream from {p["port"]} within {CONNECT_TIMEOUT:g} s '
                                 f'({tr.state}: {tr.state_message})')
        self.get_logger().info(f'K3D40 on {p["port"]}: channels {list(p["channels"])}, publishing '
                               f'{self.pub.topic_name} in {self.frame_id!r} while active')

    def cleanup_device(self) -> None:
        """Stop the reader and close the port."""
        tr, self.transport = self.transport, None
        if tr is not None:
            tr.stop()
            self._outage_start = None

    def make_safe(self) -> None:
        self.cleanup_device()

    # ------------------------------------------------------------------ reader thread
    def _on_frames(self, frames, _t_receipt):
        t_ns = self.get_clock().now().nanoseconds                    # stamp on receipt
        self._last_frame_crc = frames[-1].checksum
        stamps, F = self.proc.process(frames, t_ns)
        # checked and counted, not published
        if not self.active:
            self.held_inactive += len(stamps)
            return
        fid, z = self.frame_id, self._zero
        try:
            for t, f in zip(stamps, F):
                self.pub.publish(wrench_stamped(f, z, ns_to_stamp(int(t)), fid))
        except Exception:            # the context is going down (SIGINT) before on_shutdown
            if self.context.ok():
                raise

    def _on_state(self, state, message):
        now = time.monotonic()
        if self.transport is None:                   # cleaned up: the reader's last state changes
            pass
        elif state == STREAMING:
            self.proc.set_frame_rate(self.transport.device_rate)
            self.proc.reset_stream()
            self._note_identity()
            if self._outage_start is not None:
                self.last_outage_s = now - self._outage_start
                self._last_reconnect = now
                self._outage_start = None
                self.get_logger().info(f'reconnected to {self.p["port"]} after '
                                       f'{self.last_outage_s:.2f} s')
            else:
                self.get_logger().info(f'streaming from {self.p["port"]} at '
                                       f'{self.transport.device_rate} frames/s')
        elif state == FAILED:
            self.get_logger().error(f'GSV-8 on {self.p["port"]}: refusing to run: {message}')
        elif state == DISCONNECTED and self.lifecycle != 'unconfigured':
            if self._outage_start is None:
                self._outage_start = now
                self.get_logger().warning(f'GSV-8 disconnected: {message}')
        try:
            self._diag_gc.trigger()
        except Exception:       # node shutting down
            pass

    def _note_identity(self):
        """
        Log the device identity on connect and put its serial number into the hardware_id.

        Logged again only when another device appears; the hardware_id is the diagnostics' one.
        """
        tr, port = self.transport, self.p['port']
        ident = tr.identity
        if ident.serial_no:
            self.diag.hardware_id = f'GSV-8 SN {ident.serial_no}'
        if ident.serial_no != self._serial_seen or self._serial_seen is None:
            self._serial_seen = ident.serial_no
            self.get_logger().info(f'GSV-8 on {port}: {ident.summary()}')
        for ch, t in sorted(self._range_mismatch().items()):
            self.get_logger().warning(
                f'channel {ch} input type {t.name} has range {t.range_mvv:g} mV/V, '
                f'input_range_mvv is {self.proc.input_range_mvv:g}: set input_range_mvv to the '
                'device\'s range')
        for ch, (sc, off, rng) in sorted(self._scaled_channels().items()):
            self.get_logger().warning(
                f'channel {ch}: UserScale {sc:g}, UserOffset {off:g} (input range {rng:g} mV/V): '
                'float32 values are not mV/V, so calibration_matrix (N per mV/V) does not apply; '
                'set UserScale = range, offset 0')
        if tr.rate_adjusted:
            self.get_logger().warning(f'device runs at {tr.rate_adjusted[1]:g} frames/s, asked '
                                      f'for {tr.rate_adjusted[0]:g} (it answered "OK, parameters '
                                      'changed")')

    def _scaled_channels(self):
        """Return the selected channels whose float32 output the device scales other than mV/V."""
        tr = self.transport
        return tr.identity.not_mvv() if tr.device_data_type == gsv8.FLOAT32 else {}

    def _range_mismatch(self):
        r = self.proc.input_range_mvv
        return {ch: t for ch, t in self.transport.identity.input_types.items()
                if abs(t.range_mvv - r) > 1e-6 * max(1.0, t.range_mvv)}

    # ---------------------------------------------------------------------- service
    def _on_tare(self, request, response):
        seconds = self.tare_seconds
        tr = self.transport                   # (cleanup, in another thread, may set it to None)
        if tr is None:
            response.success = False
            response.message = f'not tared: node {self.lifecycle} (configure opens the port)'
            return response
        if not tr.connected:
            response.success = False
            response.message = f'not tared: sensor not streaming ({tr.state}: {tr.state_message})'
            return response
        timeout = min(900.0, 1.5 * seconds + 1.0)
        try:
            self.proc.begin_tare(seconds)
        except (RuntimeError, ValueError) as exc:
            response.success, response.message = False, f'not tared: {exc}'
            return response
        ok, off, got = self.proc.finish_tare(timeout)
        response.success = bool(ok)
        if ok:
            response.message = (f'tared: offset [{off[0]:.6g}, {off[1]:.6g}, {off[2]:.6g}] N '
                                f'(mean of {got} samples over {seconds:g} s) subtracted from now '
                                'on')
            self.get_logger().info(response.message)
        else:
            response.message = (f'not tared: {got} samples, {seconds:g} s not covered within '
                                f'{timeout:.1f} s; offset stays [{off[0]:.6g}, {off[1]:.6g}, '
                                f'{off[2]:.6g}] N')
        return response

    # ------------------------------------------------------------------- parameters
    def _on_params(self, params):
        try:
            for prm in params:
                name, v = prm.name, prm.value
                spec = next((q for q in PARAMS if q.name == name), None)
                if spec is not None and spec.read_only:
                    raise ValueError(f'{name} is read-only: restart the node to change it')
                if name == 'calibration_matrix':
                    check_calibration(v)
                elif name == 'frame_id' and not str(v):
                    raise ValueError('frame_id must not be empty')
            for prm in params:
                name, v = prm.name, prm.value
                if name == 'calibration_matrix':
                    self.proc.set_calibration(v)
                elif name == 'filter_cutoff_hz':
                    self.proc.set_filter(v)
                elif name == 'publish_rate':
                    self.proc.set_publish_rate(v)
                elif name == 'tare_seconds':
                    self.tare_seconds = float(v)
                elif name == 'corruption_error_fraction':
                    self.corruption_error_fraction = float(v)
                elif name == 'rate_tolerance':
                    self.rate_tolerance = float(v)
                elif name == 'confirm_tolerance_n':
                    self.proc.set_confirm_tolerance(v)
                elif name == 'frame_id':
                    self.frame_id = str(v)
                elif name == 'drop_saturated':
                    self.proc.drop_saturated = bool(v)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ diagnostics
    def _diagnose(self, st):
        tr = self.transport                  # (cleanup, in another thread, may set it to None)
        if tr is not None:
            self._diagnose_device(st, tr)
        self.lifecycle_summary(st)
        self._diagnose_calibration(st)

    def _diagnose_calibration(self, st):
        """Warn while the calibration matrix is the default: the forces are uncalibrated."""
        uncalibrated = np.array_equal(np.ravel(self.proc.C), DEFAULT_C)
        st.add('calibration', 'uncalibrated (default matrix)' if uncalibrated else 'set')
        if not uncalibrated or st.level > WARN:
            return
        text = ('uncalibrated: calibration_matrix is the default (nominal sensitivity, no '
                "cross-talk); set the matrix of the sensor's test report")
        if st.level == WARN:
            st.merge_summary(WARN, text)
        else:
            st.summary(WARN, f'{st.message}; {text}' if st.message else text)

    def _diagnose_device(self, st, tr):
        pr, ps, ts = self.proc, tr.parser.stats, tr.stats
        now = time.monotonic()
        dt = max(now - self._t_prev, 1e-9)
        rate = (pr.frames - self._n_prev) / dt
        d_resync, d_crc = ps.resyncs - self._parser_prev[0], ps.crc_errors - self._parser_prev[1]
        d_sat = pr.saturated - self._sat_prev
        d_frames = pr.frames - self._n_prev
        d_invalid, d_unconf = (pr.invalid - self._invalid_prev[0],
                               pr.unconfirmed - self._invalid_prev[1])
        self._invalid_prev = (pr.invalid, pr.unconfirmed)
        self._t_prev, self._n_prev = now, pr.frames
        if pr.frame_rate is None and tr.state == STREAMING and rate > 0 \
                and now - ts.last_connect_time > dt:
            pr.set_frame_rate(rate)              # the device did not tell: use the measured rate
        self._parser_prev, self._sat_prev = (ps.resyncs, ps.crc_errors), pr.saturated

        settled = now - ts.last_connect_time > 2 * dt    # a whole period since the connect
        if tr.state == STREAMING:
            msg = f'streaming {rate:.0f} frames/s'
            if self._last_reconnect is not None and now - self._last_reconnect < 30.0:
                msg += (f'; reconnected {now - self._last_reconnect:.1f} s ago after '
                        f'{self.last_outage_s:.2f} s outage')
            st.summary(OK, msg)
            if rate == 0 and settled:
                st.merge_summary(WARN, 'no frames')
            want = self.p['data_rate'] or tr.device_rate
            if want and rate > 0 and settled and abs(rate / want - 1.0) > self.rate_tolerance:
                st.merge_summary(WARN, f'device streams {rate:.1f} frames/s, configured {want:g} '
                                 f'(off by more than {100 * self.rate_tolerance:g} %)')
            scaled = self._scaled_channels()
            if scaled:
                ch, (sc, off, rng) = next(iter(sorted(scaled.items())))
                st.merge_summary(WARN, f'channel {ch}: device UserScale {sc:g} / UserOffset '
                                 f'{off:g} make float32 values other than mV/V (range {rng:g}): '
                                 'calibration_matrix does not apply')
            if self._range_mismatch():
                ch, t = next(iter(sorted(self._range_mismatch().items())))
                st.merge_summary(WARN, f'channel {ch}: device input range {t.range_mvv:g} mV/V '
                                 f'({t.name}) != input_range_mvv {pr.input_range_mvv:g}')
        elif tr.state == FAILED:
            st.summary(ERROR, f'refusing to run: {tr.state_message}')
        elif tr.state == DISCONNECTED:
            since = (f' for {now - self._outage_start:.1f} s' if self._outage_start is not None
                     else '')
            st.summary(ERROR, f'disconnected{since}: {tr.state_message}')
        else:
            st.summary(WARN, f'{tr.state}: {tr.state_message}')
        if pr.missing_channel and pr.last_channels < pr.needed_channels:
            st.merge_summary(ERROR,
                             f'device sends {pr.last_channels} channels, `channels` needs channel '
                             f'{pr.needed_channels}: set tx_channels or channels')
        if d_sat:
            st.merge_summary(WARN, f'input saturated on {d_sat} frames'
                             + (' (not published)' if pr.drop_saturated else ''))
        d_corrupt = d_resync + d_crc + d_invalid + d_unconf
        if d_corrupt:
            frac = d_corrupt / max(1, d_frames + d_resync + d_crc)
            text = (f'{d_resync} resyncs, {d_crc} CRC errors, {d_invalid} implausible'
                    + (f', {d_unconf} unconfirmed' if pr.confirm_tolerance_n else '')
                    + f' frames since last report ({100 * frac:.2g} % of the stream)')
            if frac > self.corruption_error_fraction:
                st.merge_summary(ERROR, text + ': the link corrupts data (cable, interference)'
                                 + ('' if ps.crc_errors or self._checked_stream() else
                                    '; without checksums corruption inside the input range goes '
                                    'unseen: use the checksum interface (or '
                                    'confirm_tolerance_n)'))
            else:
                st.merge_summary(WARN, text)
        ident = tr.identity
        st.add('connection', tr.state)
        st.add('port', tr.port)
        st.add('serial number', ident.serial_no or 'unknown')
        st.add('firmware', ident.firmware or 'unknown')
        st.add('model', ident.interface.model_name if ident.interface else 'unknown')
        st.add('input types', ', '.join(f'ch{c} {t.name} {t.range_mvv:g} mV/V'
                                        for c, t in sorted(ident.input_types.items()))
               or 'unknown')
        st.add('configured data rate (Hz)',
               float(self.p['data_rate']) if self.p['data_rate'] else 'device')
        st.add('frame rate (Hz)', float(rate))
        st.add('device data rate (Hz)',
               tr.device_rate if tr.device_rate is not None else 'unknown')
        st.add('data type', gsv8.DATA_TYPE_NAMES.get(tr.device_data_type, 'unknown'))
        st.add('channels sent',
               tr.device_channels if tr.device_channels is not None else 'unknown')
        st.add('frames', pr.frames)
        st.add('published', pr.published - self.held_inactive)
        st.add('held while inactive', self.held_inactive)
        st.add('resyncs', ps.resyncs)
        st.add('crc errors', ps.crc_errors)
        st.add('bytes discarded', ps.bytes_discarded)
        st.add('saturated frames', pr.saturated)
        st.add('multi-axis errors', pr.multi_axis_errors)
        st.add('implausible frames', pr.invalid)
        st.add('unconfirmed frames', pr.unconfirmed)
        st.add('changed answers (0x01)', ts.changed_answers)
        st.add('frames missing a channel', pr.missing_channel)
        st.add('connects', ts.connects)
        st.add('reconnects', max(0, ts.connects - 1))
        st.add('disconnects', ts.disconnects)
        st.add('open failures', ts.open_failures)
        st.add('setup failures', ts.setup_failures)
        st.add('command timeouts', ts.command_timeouts)
        st.add('config writes', ts.config_writes)
        st.add('last outage (s)', float(self.last_outage_s))
        st.add('last error', ts.last_error or 'none')
        if ts.callback_errors:
            st.merge_summary(ERROR, f'{ts.callback_errors} frame batches failed in processing: '
                                    f'{ts.last_error}')
        st.add('tare offset (N)', ' '.join(f'{x:.6g}' for x in pr.offset))

    def _checked_stream(self) -> bool:
        """Tell whether the device sends checksummed measurement frames (seen in the stream)."""
        return bool(self._last_frame_crc)


def main(args=None) -> int:
    # two threads: the tare service may wait for samples while diagnostics run
    return run_node(K3d40Node, args=args, executor_factory=lambda: JoiningMultiThreadedExecutor(2))


if __name__ == '__main__':
    raise SystemExit(main())
