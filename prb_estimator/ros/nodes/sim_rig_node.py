"""
sim_rig_node: the simulated lab (docs/interfaces.md).

Subscribes `coil_currents`; publishes the two camera streams rendered from the true shape,
`constraints` (latched), the ground truth `sim/shape`, `sim/tip_pose` and `sim/contact_<i>/wrench`,
and serves one emulated GSV-8 per fixture on a pseudo-terminal (paths logged and written to
`pty_dir/fixture_<i>`).

The physics (:class:`prb_estimator.core.sim.rig.SimRig`: coil model → reference rod with fixtures
and the magnetic tip) runs in a process of its own (:class:`prb_estimator.core.sim.rig_process.
RigProcess`), stepped by a worker thread that always takes the newest currents: a solve holds
its own interpreter, so the cameras, the emulated amplifiers and the publishers here never wait
for it. Only a change of the currents is solved; their repeats at the field rate are the state
already had (a failed solve is not tried again until they change). `camera_stamp: state` stamps a
frame with the moment it was taken and shows the state of that moment: a tick while the rig
solves new currents is rendered once they are solved (prb_estimator.core.sim.frame_clock).

`realism` (prb_estimator.core.sim.realism): `ideal` simulates the nominal model itself ("model-form
error only"); `lab` draws the truth from `realism_seed` within the `lab.*` uncertainties (E, |μ|
and its tilt, magnet mass, a finite magnet, the tube's weight, Biot–Savart coils with gain errors,
compliant fixtures, camera extrinsic error and lens distortion), publishes the fixture positions
as measured (with noise), CameraInfo as calibrated, and writes the Hall-probe field-map
calibration of its coils to `field_map_out` for coil_field_node. The drawn truth stays in this
process (logged, never published except as the `sim/*` ground truth).

`obstacles` (not 'none'): rigid rings and/or a wall placed from `obstacle_seed` on the truth's
tube (prb_estimator.core.sim.obstacle_layout: sized for its contact field sequence), which the
estimator is not told about. The truth's contacts on them are published, base to tip, in
`obstacle_slots` slots `sim/obstacle_contact_<j>/{wrench,point,arc_length}` (a slot without a
contact: zeros), and the obstacles as markers on `sim/obstacles` (latched).
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image, MagneticField
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from msg_adapters import geometry as geo, image as img, magnetic as mag
from msg_adapters.obstacles import obstacle_markers
from prb_estimator.core.coils.model import load_coil_config
from prb_estimator.core.diagnostics import ERROR, OK, WARN, RateMeter
from prb_estimator.core.gsv8.emulator import Gsv8Emulator, default_calibration
from prb_estimator.core.parameters.schema import ParameterError
from prb_estimator.ros.diagnostics import DiagnosticsPublisher
from prb_estimator.ros.latest_worker import LatestWorker
from prb_estimator.ros.node_runner import run_node
from prb_estimator.ros.parameters import declare_schema
from prb_estimator.ros.qos_watch import watch_qos
from prb_estimator.core.parameters.files import config_path
from prb_estimator.core.parameters.sim_rig_node import SCHEMA
from prb_estimator.core.sim.realism import (LAB_VALUES, LabProfile, Nominal, draw_truth,
                                            hall_probe_field_map, ideal_truth)
from prb_estimator.core.sim.frame_clock import FrameClock
from prb_estimator.core.sim.obstacle_layout import contact_sequence, place_obstacles
from prb_estimator.core.sim.rig import RigConfig, SensorModel, SimRig
from prb_estimator.core.sim.rig_process import RigProcess
from prb_estimator.core.vision.camera import load_stereo_cameras
from prb_estimator.core.vision.renderer import Effects, Renderer

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
IMAGES = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE,
                    history=HistoryPolicy.KEEP_LAST)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)


def _config_file(name: str, value: str) -> str:
    path = Path(value) if value else config_path(name)
    if not path.is_file():
        raise ParameterError(f'cannot find {path}; set the parameter to its path')
    return str(path)


PARAMS = SCHEMA.params


class SimRigNode(Node):
    def __init__(self):
        super().__init__('sim_rig_node')
        watch_qos(self)                 # qos_overrides.* parameters, incompatible-QoS diagnostics
        v = self.values = declare_schema(self, SCHEMA)
        arcs = tuple(float(s) for s in v['contact_arc_lengths'])
        offs = np.asarray(v['fixture_offsets'], float)
        if offs.size < 3 * len(arcs):
            raise ParameterError(f'fixture_offsets needs 3 values per fixture ({3 * len(arcs)}), '
                                 f'got {offs.size}')
        p, R = geo.pose7_to_np(v['base_pose'])
        self.coil_cfg = load_coil_config(_config_file('coils.yaml', v['coil_config']))
        nominal = Nominal(v['youngs_modulus'], v['dipole_moment'], v['magnet_mass'])
        if v['realism'] == 'lab':
            try:
                profile = LabProfile.from_values({name: v[f'lab.{name}']
                                                  for name, *_ in LAB_VALUES})
            except ValueError as exc:
                raise ParameterError(str(exc)) from exc
            self.lab = draw_truth(profile, v['realism_seed'], nominal, len(self.coil_cfg.names),
                                  len(arcs))
        else:
            self.lab = ideal_truth(nominal, len(self.coil_cfg.names), len(arcs))
        lab = self.lab
        self.coils = lab.coil_model(self.coil_cfg)
        self.rig = SimRig(RigConfig(length=v['length'], youngs_modulus=lab.youngs_modulus,
                                    second_moment=v['second_moment'], poisson=v['poisson'],
                                    contact_arc_lengths=arcs,
                                    fixture_offsets=tuple(
                                        map(tuple, offs[:3 * len(arcs)].reshape(-1, 3))),
                                    dipole_moment=lab.dipole_moment, magnet_mass=lab.magnet_mass,
                                    gravity_world=tuple(v['gravity']), base_position=tuple(p),
                                    base_rotation=R,
                                    steps=v['rod_steps'], magnet_length=lab.magnet_length,
                                    dipole_direction=tuple(lab.dipole_direction),
                                    linear_density=lab.linear_density,
                                    fixture_compliance=lab.fixture_compliance), self.coils)
        self.get_logger().info(f'realism: {lab.label}; truth {lab.summary(nominal)}')
        self.layout = None
        if v['obstacles'] != 'none':
            fields = [st.field for st in contact_sequence(b=v['obstacle_field'])]
            try:
                self.layout = place_obstacles(self.rig, v['obstacle_seed'], v['obstacles'],
                                              v['obstacle_count'], fields)
            except RuntimeError as exc:
                raise ParameterError(f'obstacles: {v["obstacles"]!r} with obstacle_seed '
                                     f'{v["obstacle_seed"]}: {exc} (rings need the tube free '
                                     'to swing: fewer fixtures, or another seed)') from exc
            self.rig = SimRig(replace(self.rig.cfg, obstacles=self.layout.obstacles), self.coils)
            info = self.layout.info
            self.get_logger().info(
                f'obstacles: {v["obstacles"]} (seed {v["obstacle_seed"]}): '
                + '; '.join(f'{o.kind} {o.to_dict()}' for o in self.layout.obstacles)
                + f'; designed at arc lengths {np.round(info["design_arcs"], 4).tolist()} m, '
                f'contacts on {self.layout.contact_share:.0%} of the contact sequence')
        if lab.realism == 'lab' and v['field_map_out']:
            out = Path(v['field_map_out'])
            out.parent.mkdir(parents=True, exist_ok=True)
            tmp = out.with_name(out.name + '.tmp.npz')
            hall_probe_field_map(lab, self.coil_cfg, v['realism_seed']).save_npz(tmp)
            os.replace(tmp, out)               # complete before anyone sees it
            self.get_logger().info(f'Hall-probe field map written to {out}')
        self.rng = np.random.default_rng(v['seed'])
        self.truth, self.truth_stamp = None, None
        self._truth_lock = threading.Lock()
        nominal_cams = load_stereo_cameras(_config_file('stereo_tracker.yaml', v['camera_config']))
        # CameraInfo: the lab's calibration; the renderer: the cameras as they really are
        self.cameras = dict(zip(('camera_top', 'camera_side'),
                                lab.calibrated_cameras(nominal_cams)))
        self.renderer = Renderer(lab.render_cameras(nominal_cams))
        # force sensors: one emulated GSV-8 per fixture
        Path(v['pty_dir']).mkdir(parents=True, exist_ok=True)
        self.sensors, self.emulators = [], []
        for k in range(len(arcs)):
            off = self.rng.normal(0.0, v['sensor_offset'], 3)
            xt = np.eye(3) + self.rng.uniform(-1, 1,
                                              (3, 3)) * v['sensor_crosstalk'] * (1 - np.eye(3))
            self.sensors.append(SensorModel(offset=off, crosstalk=xt, noise=v['sensor_noise']))
            link = str(Path(v['pty_dir']) / f'fixture_{k + 1}')
            emu = Gsv8Emulator(channels=3, rate=v['sensor_rate'], checksum=True, link=link,
                               calibration=default_calibration(), seed=int(v['seed']) + k,
                               mvv_source=self._mvv_source(k))
            emu.start()
            self.emulators.append(emu)
            self.get_logger().info(f'fixture {k + 1}: emulated GSV-8 on {emu.slave_path} (link '
                                   f'{link})')
        # publishers
        self.pub_img, self.pub_info = {}, {}
        # images reliable (shallow queue): best effort loses most 640×480 frames over loopback in
        # Python, and a reliable publisher serves sensor-data (best-effort) subscribers too
        for name in self.cameras:
            self.pub_img[name] = self.create_publisher(Image, f'{name}/image_raw', IMAGES)
            # (camera_info is small: the depth of the other streams, so a recorder that lags
            # for a moment loses none; an image stream keeps two)
            self.pub_info[name] = self.create_publisher(CameraInfo, f'{name}/camera_info',
                                                        RELIABLE)
        self.pub_constraints = self.create_publisher(PoseArray, 'constraints', LATCHED)
        self.pub_shape = self.create_publisher(PathMsg, 'sim/shape', RELIABLE)
        self.pub_tip = self.create_publisher(PoseStamped, 'sim/tip_pose', RELIABLE)
        self.pub_field = self.create_publisher(MagneticField, 'sim/field', RELIABLE)
        self.pub_contacts = [self.create_publisher(WrenchStamped, f'sim/contact_{k + 1}/wrench',
                                                   RELIABLE)
                             for k in range(len(arcs))]
        # the truth's obstacle contacts, slot j = the j-th contact from the base
        self.pub_obstacle = []
        self.obstacle_dropped = 0
        if self.layout is not None:
            for j in range(1, v['obstacle_slots'] + 1):
                base = f'sim/obstacle_contact_{j}'
                self.pub_obstacle.append((
                    self.create_publisher(WrenchStamped, f'{base}/wrench', RELIABLE),
                    self.create_publisher(PointStamped, f'{base}/point', RELIABLE),
                    self.create_publisher(Vector3Stamped, f'{base}/arc_length', RELIABLE)))
            self.pub_obstacles = self.create_publisher(MarkerArray, 'sim/obstacles', LATCHED)
            self.pub_obstacles.publish(obstacle_markers(self.layout.obstacles,
                                                        self.get_clock().now().to_msg(),
                                                        'prb_base'))
        T = lab.measured_fixtures(self.rig.fixture_targets)     # what the lab measured of them
        self.pub_constraints.publish(geo.np_to_pose_array(T, np.tile(np.eye(3), (len(T), 1, 1)),
                                                          self.get_clock().now().to_msg(),
                                                          'prb_base'))
        self.create_subscription(Float64MultiArray, 'coil_currents', self.on_currents, RELIABLE)
        # physics in a process of its own, stepped by a worker that takes the newest currents
        self.solves, self.failures, self.last_error = 0, 0, ''
        self.rate = RateMeter(5.0)
        self._warm_started = None
        self.physics = RigProcess(self.rig.cfg, self.coils)
        self.worker = LatestWorker(self._physics, 'sim_physics', self._physics_error)
        # the moments the states shown hold from (camera_stamp 'state')
        self.frame_clock = FrameClock(self._now_ns())
        # the rig at rest, before any command
        zero = np.zeros(self.coils.n_coils)
        self.worker.put((zero, self.frame_clock.command(zero, self.frame_clock.arrival_ns)))
        # the cameras on a thread of their own: a solve in progress never holds up a frame
        self.cameras_worker = LatestWorker(lambda _: self.render(), 'sim_cameras',
                                           self._physics_error)
        self.create_timer(1.0 / v['camera_rate'], lambda: self.cameras_worker.put(None))
        self.diag = DiagnosticsPublisher(self, 'sim_rig', v['diagnostics_period'])
        self.diag.add('sim_rig', self.diagnose)

    def _mvv_source(self, k: int):
        C_inv = np.linalg.inv(default_calibration())
        # this emulator thread's own
        rng = np.random.default_rng(int(self.values['seed']) * 101 + k)

        def source(t: float):
            truth = self.truth
            # force on the sensor
            f = np.zeros(3) if truth is None else -truth.contact_forces[k]
            return C_inv @ self.sensors[k].read(f, rng)
        return source

    def on_currents(self, msg: Float64MultiArray) -> None:
        currents = mag.array_to_np(msg)
        if currents.shape != (self.coils.n_coils,) or not np.all(np.isfinite(currents)):
            self.last_error = f'coil_currents rejected: need {self.coils.n_coils} finite values'
            return
        arrival_ns = self.frame_clock.command(currents, self._now_ns())
        if arrival_ns is not None:          # new currents (a repeat is the state already had)
            self.worker.put((currents, arrival_ns))

    def _now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _physics(self, command) -> None:
        """Solve the rig for the newest currents (on the LatestWorker thread)."""
        currents, arrival_ns = command
        try:
            truth, self._warm_started = self.physics.step(currents)
        except Exception:
            self._shown(arrival_ns)                 # the last good state stays: shown from now
            raise
        if not truth.converged:
            self.failures += 1
            self.last_error = 'reference rod did not converge: truth kept from the last good state'
            self._shown(arrival_ns)
            return
        with self._truth_lock:      # state and its publication in one order (see render)
            # 'state': the truth holds from its currents' arrival (the quasi-static rig is at
            # that equilibrium from then on); 'capture': stamped once solved
            stamp_ns = arrival_ns if self.values['camera_stamp'] == 'state' else self._now_ns()
            self.truth, self.truth_stamp = truth, Time(nanoseconds=stamp_ns).to_msg()
            ready = self.frame_clock.solved(arrival_ns)
            self._publish_truth(truth, self.truth_stamp)
        if ready:
            self.cameras_worker.put(None)
        self.solves += 1
        self.rate.tick(time.monotonic())

    def _shown(self, arrival_ns: int) -> None:
        """Note the last good state shown; render the frame of a camera tick that waited."""
        with self._truth_lock:
            ready = self.frame_clock.solved(arrival_ns)
        if ready:
            self.cameras_worker.put(None)

    def _physics_error(self, exc: Exception) -> None:
        # outside the coil model or bad currents: keep the last truth
        self.failures += 1
        self.last_error = f'physics step failed: {exc}'

    def _publish_truth(self, t, stamp) -> None:
        f = 'prb_base'
        self.pub_shape.publish(geo.np_to_path(t.shape, t.frames, stamp, f))
        self.pub_tip.publish(geo.pose_stamped(t.tip_position, t.tip_rotation, stamp, f))
        self.pub_field.publish(mag.np_to_field(t.field_world, stamp, 'world'))
        for k, pub in enumerate(self.pub_contacts):
            pub.publish(geo.wrench_stamped(t.contact_forces[k], np.zeros(3), stamp, f))
        if self.pub_obstacle:
            self._publish_obstacle_contacts(t, stamp)

    def _publish_obstacle_contacts(self, t, stamp) -> None:
        """Publish the truth's obstacle contacts, base to tip, one per slot (zeros: none)."""
        s, P, F = t.obstacle_arc_lengths, t.obstacle_points, t.obstacle_forces
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(P)) and np.all(np.isfinite(F))):
            self.last_error = 'obstacle contact not finite: not published'
            return
        self.obstacle_dropped = max(0, len(s) - len(self.pub_obstacle))
        f = 'prb_base'
        for j, (pub_w, pub_p, pub_s) in enumerate(self.pub_obstacle):
            held = j < len(s)
            pub_w.publish(geo.wrench_stamped(F[j] if held else np.zeros(3), np.zeros(3), stamp,
                                             f))
            pub_p.publish(geo.point_stamped(P[j] if held else np.zeros(3), stamp, f))
            pub_s.publish(geo.vector3_stamped([s[j] if held else 0.0, 0.0, 1.0 if held else 0.0],
                                              stamp, f))

    def render(self) -> None:
        with self._truth_lock:       # never republish a truth older than one already published
            t, t_stamp = self.truth, self.truth_stamp
            if t is None:
                return
            self._publish_truth(t, t_stamp)      # late subscribers see the truth too
            # 'state': prb_estimator.core.sim.frame_clock (with the truth: of the same state);
            # 'capture': now
            stamp_ns = (self.frame_clock.frame(self._now_ns())
                        if self.values['camera_stamp'] == 'state' else self._now_ns())
        if stamp_ns is None:
            return
        stamp = Time(nanoseconds=stamp_ns).to_msg()
        images = self.renderer.render(t.shape, Effects(noise_sigma=self.values['image_noise'],
                                                       blur_sigma=self.values['image_blur'],
                                                       seed=int(self.rng.integers(1 << 30))))
        for (name, cam), im in zip(self.cameras.items(), images):
            frame = f'{name}_optical'
            self.pub_info[name].publish(img.dict_to_camera_info(cam.camera_info_fields(), stamp,
                                                                frame))
            self.pub_img[name].publish(img.numpy_to_image(im, 'bgr8', stamp, frame))

    def diagnose(self, st) -> None:
        st.add('physics_solves', self.solves)
        st.add('physics_failures', self.failures)
        st.add('physics_rate_hz', self.rate.rate(time.monotonic()))
        st.add('camera_frames_held', self.frame_clock.held)
        st.add('camera_frames_late', self.frame_clock.late)
        if self.truth is not None:
            st.add('last_solve_time_s', self.truth.solve_time)
        for k, emu in enumerate(self.emulators):
            st.add(f'fixture_{k + 1}_pty', emu.slave_path or 'unplugged')
        st.add('realism', self.lab.label)
        if self.layout is not None:
            st.add('obstacles', self.values['obstacles'])
            if self.truth is not None:
                st.add('obstacle_contacts', len(self.truth.obstacle_contacts))
                forces = [c.magnitude for c in self.truth.obstacle_contacts]
                st.add('obstacle_force_max_n', max(forces, default=0.0))
            if self._warm_started is not None:
                st.add('obstacle_warm_started', self._warm_started)
        st.summary(OK, 'simulating')
        if self.truth is None:
            st.merge_summary(WARN, 'no coil_currents yet')
        if self.obstacle_dropped:
            st.merge_summary(WARN, f'{self.obstacle_dropped} obstacle contact(s) beyond '
                             f'obstacle_slots not published')
        if self.last_error:
            st.merge_summary(ERROR if 'did not converge' in self.last_error else WARN,
                             self.last_error)
        if self.physics.ended:
            st.merge_summary(ERROR, self.physics.ended)

    def before_exit(self) -> None:
        self.physics.close()            # first: the worker may be waiting on a solve
        self.worker.stop()
        self.cameras_worker.stop()
        for emu in self.emulators:
            emu.stop()


def main(args=None) -> int:
    return run_node(SimRigNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
