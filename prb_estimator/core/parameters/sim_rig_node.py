"""
Declare sim_rig_node's parameters: the simulated lab's truth.

Never shared with the estimator's model unless a test says "model-form error only".
"""
from __future__ import annotations

from prb_estimator.core.model import catheter
from prb_estimator.core.parameters.schema import NodeSchema, Param

PARAMS = [
    Param('length', catheter.LENGTH, 'manipulator length', (1e-3, 10.0), read_only=True, unit='m'),
    Param('youngs_modulus', catheter.YOUNGS_MODULUS, "Young's modulus", (1e3, 1e12),
          read_only=True, unit='Pa'),
    Param('second_moment', catheter.SECOND_MOMENT, 'second moment of area', (1e-20, 1e-3),
          read_only=True, unit='m^4'),
    Param('poisson', catheter.POISSON, "Poisson's ratio (torsion stiffness)", (-0.99, 0.5),
          read_only=True),
    Param('contact_arc_lengths', list(catheter.CONTACT_ARC_LENGTHS), 'fixture arc lengths',
          (0.0, 10.0), read_only=True, unit='m'),
    Param('fixture_offsets', [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
          'lateral shift of each fixture from where the rod rests at zero field (3 per fixture)',
          (-0.05, 0.05), read_only=True, unit='m'),
    Param('dipole_moment', catheter.DIPOLE_MOMENT, '|μ| of the tip magnet', (0.0, 100.0),
          read_only=True, unit='A m^2'),
    Param('magnet_mass', catheter.MAGNET_MASS, 'tip magnet mass', (0.0, 1.0), read_only=True,
          unit='kg'),
    Param('gravity', list(catheter.GRAVITY), 'gravity in world', (-100.0, 100.0), read_only=True,
          unit='m/s^2', size=3),
    Param('base_pose', [-0.08, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], 'prb_base in world '
          '[x,y,z,qx,qy,qz,qw]', read_only=True, size=7),
    Param('rod_steps', 16, 'RK4 steps of the reference rod', (4, 4096), read_only=True),
    Param('coil_config', '', "coil layout YAML; '' = config/coils.yaml", read_only=True),
    Param('camera_config', '', "camera params file; '' = config/stereo_tracker.yaml",
          read_only=True),
    Param('camera_rate', 15.0, 'rendered camera frames per second', (0.1, 200.0), read_only=True,
          unit='Hz'),
    Param('camera_stamp', 'capture', "'capture': each frame stamped when rendered, of the "
          "newest state solved (while the rig solves newer currents, the state before them); "
          "'state': each frame stamped with the moment it was taken and of the state at that "
          "moment: a frame taken while the rig solves newer currents is rendered once they are "
          "solved (camera_frames_late), one taken during a longer solve is dropped "
          "(camera_frames_held); never an image paired with the field of another state",
          read_only=True, choices=('capture', 'state')),
    Param('image_noise', 2.0, 'camera noise, grey levels', (0.0, 100.0)),
    Param('image_blur', 0.6, 'camera blur', (0.0, 20.0), unit='px'),
    Param('sensor_rate', 100.0, 'GSV-8 frames per second per sensor', (1.0, 12000.0),
          read_only=True, unit='Hz'),
    Param('sensor_noise', 0.002, 'force-sensor noise (standard deviation per axis)', (0.0, 10.0),
          read_only=True, unit='N'),
    Param('sensor_offset', 0.02, 'force-sensor zero offset scale (tare removes it)', (0.0, 10.0),
          read_only=True, unit='N'),
    Param('sensor_crosstalk', 0.005, 'force-sensor crosstalk, fraction of the other axes',
          (0.0, 0.2), read_only=True),
    Param('pty_dir', '/tmp/prb_sim', 'folder for the emulated GSV-8 links fixture_<i> (symlinks '
          'to the ptys)', read_only=True),
    Param('seed', 1, 'random seed of the sensor and image noise', (0, 2 ** 31 - 1),
          read_only=True),
    Param('realism', 'ideal', "'ideal': truth = the nominal model (model-form error only); 'lab': "
          'truth drawn from realism_seed within the lab.* uncertainties '
          '(prb_estimator.core.sim.realism)', read_only=True, choices=('ideal', 'lab')),
    Param('realism_seed', 1, 'seed of the lab draw (truth parameters, coil gains, fixture and '
          'camera errors)', (0, 2 ** 31 - 1), read_only=True),
    Param('field_map_out', '', 'lab: write the Hall-probe field-map calibration (.npz) here for '
          "coil_field_node; '' = do not", read_only=True),
    # the lab profile: how far the truth is from the nominal values above, what the lab measures
    Param('lab.youngs_modulus_rel', 0.10, "Young's modulus of the tube: nominal × (1 ± this), "
          'uniform', (0.0, 0.9), read_only=True),
    Param('lab.dipole_moment_rel', 0.05, 'dipole moment ‖μ‖ of the magnet: nominal × (1 ± this), '
          'uniform', (0.0, 0.9), read_only=True),
    Param('lab.dipole_tilt_max_deg', 3.0, 'magnetisation tilted from the tube axis by up to this',
          (0.0, 45.0), read_only=True, unit='deg'),
    Param('lab.magnet_mass_rel', 0.05, 'magnet mass: nominal × (1 ± this), uniform', (0.0, 0.9),
          read_only=True),
    Param('lab.magnet_length', catheter.MAGNET_LENGTH, 'the magnet is a rigid body of this length '
          'over the end of the tube (4 rings × 2 mm); field, magnetic force and its weight at '
          'its centre', (0.0, 0.05), read_only=True, unit='m'),
    Param('lab.tube_linear_density', catheter.TUBE_LINEAR_DENSITY, "the tube's own weight per "
          'length (PEBAX 1010 kg/m³, OD 2, ID 1.2 mm)', (0.0, 1.0), read_only=True, unit='kg/m'),
    Param('lab.coil_loop_radius', 0.03, 'coils are Biot–Savart loop packs of this mean radius',
          (1e-3, 0.5), read_only=True, unit='m'),
    Param('lab.coil_radial_width', 0.02, 'radial extent of each winding pack', (0.0, 0.5),
          read_only=True, unit='m'),
    Param('lab.coil_length', 0.04, 'axial extent of each winding pack', (0.0, 0.5), read_only=True,
          unit='m'),
    Param('lab.coil_gain_rel', 0.03, 'per-coil current gain error (driver/sensor): actual = '
          'commanded × (1 ± this)', (0.0, 0.5), read_only=True),
    Param('lab.hall_noise_rel', 0.01, 'Hall-probe noise of the field-map calibration, σ per '
          'component relative to ‖B‖', (0.0, 0.5), read_only=True),
    Param('lab.hall_spacing', 0.0125, 'grid spacing of the field-map calibration (coarse)',
          (1e-3, 0.1), read_only=True, unit='m'),
    Param('lab.hall_half_width', 0.05, 'the calibrated cube spans the workspace centre ± this',
          (1e-3, 0.2), read_only=True, unit='m'),
    Param('lab.hall_fit_degree', 8, 'degree of the harmonic-polynomial fit of the measurements',
          (1, 12), read_only=True),
    Param('lab.field_map_spacing', 0.005, 'grid spacing of the field map written from the fit',
          (5e-4, 0.1), read_only=True, unit='m'),
    Param('lab.fixture_position_noise', 0.2e-3, 'σ per held axis (y, z) of the measured fixture '
          'positions published on `constraints`', (0.0, 0.01), read_only=True, unit='m'),
    Param('lab.fixture_compliance', 1e-3, 'fixtures yield by this much per newton of reaction',
          (0.0, 1.0), read_only=True, unit='m/N'),
    Param('lab.camera_position_error', 0.5e-3, "renderer cameras' positions off the tracker's "
          'calibration by up to this', (0.0, 0.01), read_only=True, unit='m'),
    Param('lab.camera_rotation_error_deg', 0.02, "renderer cameras' orientations off the "
          'calibration by up to this', (0.0, 5.0), read_only=True, unit='deg'),
    Param('lab.lens_k1', -0.10, 'radial distortion k1 of both lenses (plumb bob)', (-1.0, 1.0),
          read_only=True),
    Param('lab.lens_k2', 0.05, 'radial distortion k2 of both lenses', (-1.0, 1.0), read_only=True),
    Param('lab.lens_calibration_error', 0.05, 'CameraInfo distortion = true × (1 ± this), uniform '
          'per coefficient', (0.0, 1.0), read_only=True),
    # obstacles the estimator is not told about (prb_estimator.core.sim.obstacle_layout)
    Param('obstacles', 'none', "rigid obstacles the field bends the tube into: 'none'; 'rings' "
          '(obstacle_count rings threaded on the tube); \'wall\' (a plane the tube meets with '
          "its end); 'mixed' (a ring and a wall); placed from obstacle_seed for the contact "
          'field sequence (prb_estimator.core.sim.obstacle_layout)', read_only=True,
          choices=('none', 'rings', 'wall', 'mixed')),
    Param('obstacle_seed', 1, 'seed of the obstacle layout (arc lengths, sides, clearances)',
          (0, 2 ** 31 - 1), read_only=True),
    Param('obstacle_count', 2, "number of rings with obstacles: 'rings'", (1, 2), read_only=True),
    Param('obstacle_field', 0.008, 'field magnitude of the contact sequence the layout is sized '
          'for (its clearances give 18-30 mN at the design steps)', (0.001, 0.03),
          read_only=True, unit='T'),
    Param('obstacle_slots', 4, 'obstacle contacts published, sim/obstacle_contact_<j>/* for j = 1 '
          'to this (base to tip); a slot without a contact publishes zeros', (1, 16),
          read_only=True),
    Param('diagnostics_period', 1.0, 'diagnostics period', (0.05, 60.0), read_only=True, unit='s'),
]


def check_fixtures(v: dict) -> None:
    """Check that fixture_offsets has three values per fixture."""
    n = len(v['contact_arc_lengths'])
    if len(v['fixture_offsets']) < 3 * n:
        raise ValueError(f'fixture_offsets needs 3 values per fixture ({3 * n}), got '
                         f'{len(v["fixture_offsets"])}')


SCHEMA = NodeSchema('sim_rig_node', PARAMS, checks=[check_fixtures], config='sim_rig.yaml',
                    logged=('length', 'youngs_modulus', 'second_moment', 'contact_arc_lengths',
                            'base_pose', 'coil_config', 'camera_config', 'pty_dir'), header="""\
sim_rig_node: the simulated lab (reference rod, coils, cameras, emulated GSV-8 sensors).""")
