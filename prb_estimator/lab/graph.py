"""
Describe the simulated lab's ROS graph as data (no ROS imports).

Which nodes run, in which namespace, with which config file, parameters and remappings. `prb
demo` and the closed-loop scenario start it with the pure-Python bringup
(prb_estimator.ros.bringup); launch/sim_lab.launch.py turns the same list into launch_ros Node
actions. Every node's parameters are checked against its schema when the graph is made, so a
wrong name or value fails here, not in a child process.

The shipped config files carry the schemas' defaults (what a rig starts from); the values only
the simulated lab needs are the node specs' parameters here: the emulated sensors' calibration
matrix, the coil order of the lab's coil model, the PRB set and the lab's geometry.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from prb_estimator.core.gsv8.emulator import default_calibration
from prb_estimator.core.model import catheter
from prb_estimator.core.parameters import SCHEMAS, load
from prb_estimator.core.parameters.files import config_path

# prb_base in world: the tip near the coils' centre
BASE_POSE = [-0.08, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
# m, world: the magnet at rest, until a tip pose arrives
MAGNET_START = [0.0, 0.0, -0.013]
# the emulated GSV-8 links fixture_<i>
PTY_DIR = '/tmp/prb_sim'
# the emulated K3D40s' calibration matrix (N per mV/V, row-major), as from a sensor's test report
SENSOR_CALIBRATION = default_calibration().ravel().tolist()
# the coil node re-aims at the tracked magnet when it moved more than the stereo tracker's noise
# (tip steps between frames at rest: median 8 µm, 1.8 mrad): the currents do not chatter with it
TIP_DEADBANDS = {'tip_pose_deadband': 5e-5, 'tip_direction_deadband': 5e-3}
# coil_currents in the order of the lab's coil model (config/coils.yaml)
COIL_NAMES = [f'coil_{k}' for k in range(1, 7)]


@dataclass(frozen=True)
class NodeSpec:
    """
    One node of the graph.

    Executable (= node name = prb_estimator.ros.nodes.<executable>), namespace ('' = root), its
    shipped config file (config/<node>.yaml) and parameters over it.
    """

    executable: str
    namespace: str = ''
    params: dict = field(default_factory=dict)
    remaps: dict = field(default_factory=dict)
    use_config: bool = True

    @property
    def name(self) -> str:
        """Return the node's name: its executable's."""
        return self.executable

    @property
    def managed(self) -> bool:
        """
        Tell whether this is a lifecycle driver left unconfigured at start.

        A managed driver (prb_estimator.ros.managed_driver) with start_active false, which the
        bringup configures and activates through its lifecycle services.
        """
        return ('start_active' in SCHEMAS[self.executable]
                and self.params.get('start_active') is False)

    @property
    def module(self) -> str:
        """Return the node's module."""
        return f'prb_estimator.ros.nodes.{self.executable}'

    @property
    def key(self) -> str:
        """Return namespace/name as the bringup names its process ('fixture_1/k3d40_node')."""
        return f'{self.namespace}/{self.name}' if self.namespace else self.name

    @property
    def config(self):
        """Return the path of the shipped config file, or None."""
        cfg = SCHEMAS[self.executable].config
        return config_path(cfg) if (cfg and self.use_config) else None

    def values(self) -> dict:
        """Return the node's parameter values as it will read them (the one loader, checked)."""
        return load(SCHEMAS[self.executable], [self.config] if self.config else [], self.params,
                    namespace='/' + self.namespace).values


def _checked(nodes: list[NodeSpec]) -> list[NodeSpec]:
    """Return `nodes` once every node's parameters load against its schema."""
    for n in nodes:
        n.values()                       # raises ParameterError with the reason
    return nodes


def sim_lab(pty_dir: str = PTY_DIR, prb_set: str = 'table1',
            contacts=catheter.CONTACT_ARC_LENGTHS, base_pose=BASE_POSE,
            image_qos: str = 'reliable', estimator: bool = True, force_sensors: bool = True,
            sim: dict | None = None, coil: dict | None = None, realism: str = 'ideal',
            seed: int = 1, estimator_params: dict | None = None) -> list[NodeSpec]:
    """
    Return the demo's graph.

    sim_rig_node (truth, cameras, emulated GSV-8s), coil_field_node, one k3d40_node per fixture
    (namespace fixture_<i>), stereo_tracker_node and estimator_node. The k3d40 nodes get the
    emulated sensors' calibration matrix (SENSOR_CALIBRATION). `sim`, `coil` and
    `estimator_params` are extra parameters of sim_rig_node, coil_field_node and estimator_node.
    `realism` 'lab': sim_rig_node draws its truth from `seed` (prb_estimator.core.sim.realism)
    and writes the Hall-probe field map `pty_dir`/field_map.npz that coil_field_node loads
    (start it once the file exists).
    """
    contacts = [float(s) for s in contacts]
    common = {'base_pose': list(base_pose)}
    managed = {'start_active': False}      # the drivers come up by their lifecycle transitions
    if realism == 'lab':
        sim = {'realism': 'lab', 'realism_seed': int(seed), 'seed': int(seed),
               'field_map_out': field_map_path(pty_dir), **(sim or {})}
        coil = {'field_map': field_map_path(pty_dir), **(coil or {})}
    elif realism != 'ideal':
        raise ValueError(f"realism must be 'ideal' or 'lab', got {realism!r}")
    nodes = [NodeSpec('sim_rig_node',
                      params={**common, 'pty_dir': str(pty_dir), 'contact_arc_lengths': contacts,
                              'fixture_offsets': [0.0] * (3 * len(contacts)), **(sim or {})},
                      use_config=False),
             NodeSpec('coil_field_node',
                      params={**common, **managed, 'coil_names': list(COIL_NAMES),
                              'start_enabled': False, 'magnet_position': MAGNET_START,
                              **TIP_DEADBANDS, **(coil or {})},
                      remaps={'tip_pose': 'tracker/tip_pose'})]
    if force_sensors:
        nodes += [NodeSpec('k3d40_node', namespace=f'fixture_{k + 1}',
                           params={**managed, 'port': f'{pty_dir}/fixture_{k + 1}',
                                   'calibration_matrix': list(SENSOR_CALIBRATION),
                                   'frame_id': f'fixture_{k + 1}'})
                  for k in range(len(contacts))]
    nodes.append(NodeSpec('stereo_tracker_node',
                          params={**managed, 'tube_length': catheter.LENGTH,
                                  'image_qos': image_qos}))
    if estimator:
        nodes.append(NodeSpec('estimator_node',
                              params={**common, 'prb_set': prb_set,
                                      'contact_arc_lengths': contacts,
                                      **(estimator_params or {})}))
    return _checked(nodes)


def field_map_path(pty_dir: str) -> str:
    """Return where sim_rig_node writes, in `lab`, the field map of its Hall-probe calibration."""
    return f'{pty_dir}/field_map.npz'


def closed_loop(pty_dir: str, prb_set: str, measurement: str, controller: dict, contacts=(),
                sim: dict | None = None, coil: dict | None = None,
                base_pose=BASE_POSE) -> list[NodeSpec]:
    """
    Return the closed-loop scenario's graph.

    The lab without force sensors (fixtures at `contacts`, none by default), the estimator only
    when it is the measurement ('estimator'), and tip_controller_node with `controller` over its
    config file.
    """
    nodes = sim_lab(pty_dir, prb_set, contacts=contacts, base_pose=base_pose,
                    estimator=measurement == 'estimator', force_sensors=False, sim=sim, coil=coil)
    nodes.append(NodeSpec('tip_controller_node',
                          params={'base_pose': list(base_pose),
                                  'contact_arc_lengths': [float(s) for s in contacts],
                                  'prb_set': prb_set, **controller}))
    return _checked(nodes)


# the machine each node of the lab graph runs on (docs/lab-network.md, "Which node runs where"):
# the simulated rig with the coils it stands for; the K3D40 node of fixture_<i> on sensor_pc_<i>
HOSTS = {'sim_rig_node': 'coil_pc', 'coil_field_node': 'coil_pc',
         'stereo_tracker_node': 'camera_pc', 'estimator_node': 'estimator_pc',
         'tip_controller_node': 'estimator_pc'}


def host_of(spec: NodeSpec) -> str:
    """Return the lab machine `spec` runs on (HOSTS; a K3D40 node on its sensor's PC)."""
    if spec.executable == 'k3d40_node':
        return 'sensor_pc_' + spec.namespace.rsplit('_', 1)[-1]
    return HOSTS[spec.executable]
