"""sim_rig_node's parameters (the simulated lab's truth: never shared with the estimator's
model unless a test says "model-form error only")."""
from __future__ import annotations

from prb_estimator.model import catheter
from prb_estimator.parameters.schema import NodeSchema, Param

PARAMS = [
    Param('length', catheter.LENGTH, 'manipulator length', (1e-3, 10.0), read_only=True, unit='m'),
    Param('youngs_modulus', catheter.YOUNGS_MODULUS, "Young's modulus", (1e3, 1e12), read_only=True, unit='Pa'),
    Param('second_moment', catheter.SECOND_MOMENT, 'second moment of area', (1e-20, 1e-3), read_only=True,
          unit='m^4'),
    Param('poisson', catheter.POISSON, "Poisson's ratio (torsion stiffness)", (-0.99, 0.5), read_only=True),
    Param('contact_arc_lengths', list(catheter.CONTACT_ARC_LENGTHS), 'fixture arc lengths', (0.0, 10.0),
          read_only=True, unit='m'),
    Param('fixture_offsets', [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
          'lateral shift of each fixture from where the rod rests at zero field (3 per fixture)',
          (-0.05, 0.05), read_only=True, unit='m'),
    Param('dipole_moment', catheter.DIPOLE_MOMENT, '|μ| of the tip magnet', (0.0, 100.0), read_only=True,
          unit='A m^2'),
    Param('magnet_mass', catheter.MAGNET_MASS, 'tip magnet mass', (0.0, 1.0), read_only=True, unit='kg'),
    Param('gravity', list(catheter.GRAVITY), 'gravity in world', (-100.0, 100.0), read_only=True, unit='m/s^2',
          size=3),
    Param('base_pose', [-0.08, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], 'prb_base in world [x,y,z,qx,qy,qz,qw]',
          read_only=True, size=7),
    Param('rod_steps', 16, 'RK4 steps of the reference rod', (4, 4096), read_only=True),
    Param('coil_config', '', "coil layout YAML; '' = config/coils.yaml", read_only=True),
    Param('camera_config', '', "camera params file; '' = config/stereo_tracker.yaml", read_only=True),
    Param('camera_rate', 15.0, 'rendered camera frames per second', (0.1, 200.0), read_only=True, unit='Hz'),
    Param('image_noise', 2.0, 'camera noise, grey levels', (0.0, 100.0)),
    Param('image_blur', 0.6, 'camera blur', (0.0, 20.0), unit='px'),
    Param('sensor_rate', 100.0, 'GSV-8 frames per second per sensor', (1.0, 12000.0), read_only=True, unit='Hz'),
    Param('sensor_noise', 0.002, 'force-sensor noise (standard deviation per axis)', (0.0, 10.0), read_only=True,
          unit='N'),
    Param('sensor_offset', 0.02, 'force-sensor zero offset scale (tare removes it)', (0.0, 10.0), read_only=True,
          unit='N'),
    Param('sensor_crosstalk', 0.005, 'force-sensor crosstalk, fraction of the other axes', (0.0, 0.2),
          read_only=True),
    Param('pty_dir', '/tmp/prb_sim', 'folder for the emulated GSV-8 links fixture_<i> (symlinks to the ptys)',
          read_only=True),
    Param('seed', 1, 'random seed of the sensor and image noise', (0, 2 ** 31 - 1), read_only=True),
    Param('diagnostics_period', 1.0, 'diagnostics period', (0.05, 60.0), read_only=True, unit='s'),
]


def check_fixtures(v: dict) -> None:
    n = len(v['contact_arc_lengths'])
    if len(v['fixture_offsets']) < 3 * n:
        raise ValueError(f'fixture_offsets needs 3 values per fixture ({3 * n}), got {len(v["fixture_offsets"])}')


SCHEMA = NodeSchema('sim_rig_node', PARAMS, checks=[check_fixtures], config='sim_rig.yaml',
                    logged=('length', 'youngs_modulus', 'second_moment', 'contact_arc_lengths', 'base_pose',
                            'coil_config', 'camera_config', 'pty_dir'), header="""\
sim_rig_node: the simulated lab (reference rod, coils, cameras, emulated GSV-8 sensors).""")
