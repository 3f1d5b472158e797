"""The coil currents' aimed magnet pose: it follows the tracked tip; the aim loop's stability."""
import numpy as np
import pytest

from prb_estimator.core.coils.aim import MagnetAim
from prb_estimator.core.coils.inverse import CurrentSolver
from prb_estimator.core.coils.model import load_coil_config
from prb_estimator.core.model import catheter
from prb_estimator.core.sim.obstacle_layout import contact_sequence
from prb_estimator.core.sim.rig import RigConfig, SimRig

START, X = np.array([0.0, 0.0, -0.013]), np.array([1.0, 0.0, 0.0])
KICK = 2e-5                 # m: the tracker misplaces the tip once (its noise: ~8 µm median)


def test_the_first_pose_is_taken_whole_then_the_gain_is_the_share_of_the_way():
    aim = MagnetAim(START, 2 * X)
    assert np.allclose(aim.direction, X)
    p1, p2 = np.array([0.01, 0.002, -0.01]), np.array([0.02, 0.0, -0.01])
    assert aim.follow(p1, X, gain=0.3)
    assert np.array_equal(aim.position, p1)              # the parameters' guess replaced
    for k in range(1, 6):
        aim.follow(p2, X, gain=0.3)
        assert np.allclose(np.linalg.norm(aim.position - p2), 0.7 ** k * np.linalg.norm(p2 - p1))
    assert aim.used == 6 and aim.held == 0
    one = MagnetAim(START, X)
    for p in (p1, p2):
        one.follow(p, X)
        assert np.array_equal(one.position, p)           # gain 1: every pose as it comes


def test_the_direction_turns_by_the_gain_and_stays_a_unit_vector():
    aim = MagnetAim(START, X)
    aim.follow(START, X)
    y = np.array([0.0, 1.0, 0.0])
    aim.follow(START, y, gain=0.5)
    assert np.isclose(np.linalg.norm(aim.direction), 1.0)
    assert np.allclose(aim.direction, (X + y) / np.sqrt(2))
    aim.follow(START, -aim.direction, gain=0.5)          # straight back: the tracked one
    assert np.allclose(aim.direction, -(X + y) / np.sqrt(2))


def test_deadbands_hold_the_aim_against_tracker_noise():
    aim = MagnetAim(START, X)
    aim.follow(START, X, 5e-5, 5e-3)
    assert not aim.follow(START + [4e-5, 0.0, 0.0], X, 5e-5, 5e-3, gain=0.3)
    assert np.array_equal(aim.position, START) and aim.held == 1
    turned = np.array([1.0, 0.01, 0.0])                  # 10 mrad: beyond the turn band
    assert aim.follow(START, turned, 5e-5, 5e-3, gain=0.3)
    with pytest.raises(ValueError, match=r'tip_pose_gain must be in \(0, 1\]'):
        aim.follow(START, X, gain=0.0)


def _aim_loop(gain: float, frames: int) -> list:
    """
    Return |tracked tip − aim| (m) per frame of the aim loop on the free tube after a kick.

    The contact demo's full field (6 mT) and a zero-force command on the rig without fixtures;
    the currents aim at the tip the tracker saw a frame before (one frame of latency). The loop
    first settles with gain 0.3 (the field ramped up over 6 frames), then the tracker misplaces
    the tip once by KICK and the loop goes on with `gain`.
    """
    coils = load_coil_config().dipole_model()
    rig = SimRig(RigConfig(contact_arc_lengths=(), fixture_offsets=(), steps=16), coils)
    field = np.asarray(contact_sequence(b=0.006)[12].field)
    solver = CurrentSolver(coils, 20.0)
    seen = [(rig.R @ rig._rest_centre + rig.p, rig.R @ X)]
    aim = MagnetAim(*seen[0])
    errors, settle = [], 40
    for k in range(settle + frames):
        cur = solver.solve(field * min(1.0, (k + 1) / 6), aim.position, force=np.zeros(3),
                           moment=catheter.DIPOLE_MOMENT * aim.direction).currents
        t = rig.step(cur)
        if not t.converged:             # swung beyond what the rod solves from its last state
            errors.append(np.inf)
            break
        seen.append((rig.R @ t.tip_position + rig.p, rig.R @ t.tip_rotation[:, 0]))
        if k == settle - 1:
            seen[-1] = (seen[-1][0] + [0.0, 0.0, KICK], seen[-1][1])      # the kick
        if k >= settle:
            errors.append(float(np.linalg.norm(seen[-1][0] - aim.position)))
        aim.follow(*seen[-2], gain=gain if k >= settle else 0.3)
    return errors


def test_aiming_at_every_pose_swings_under_zero_force_and_the_relaxed_aim_settles():
    # aiming at every pose: 9.5 µm before the kick, then 38, 6, 56, 22, 118, 57 µm, and the
    # tube swings beyond what the rod solves from its last state (measured)
    whole = [e for e in _aim_loop(1.0, 10) if np.isfinite(e)]
    assert max(whole) > 6 * whole[0]
    # relaxed: at most 11 µm, 0.9 µm after 16 frames (measured)
    relaxed = _aim_loop(0.3, 16)
    assert max(relaxed) < 2.5e-5 and relaxed[-1] < 2e-6
