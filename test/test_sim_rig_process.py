"""The simulated rig's physics in a child process: the same truth as here, its errors, its end."""
import os
import time
from dataclasses import replace

import numpy as np
import pytest

from prb_estimator.core.coils.inverse import CurrentSolver
from prb_estimator.core.coils.model import load_coil_config
from prb_estimator.core.model import catheter
from prb_estimator.core.rod import obstacles as ob
from prb_estimator.core.sim.realism import LabProfile, Nominal, draw_truth
from prb_estimator.core.sim.rig import RigConfig, SimRig
from prb_estimator.core.sim.rig_process import RigProcess

CFG = load_coil_config()
COILS = CFG.dipole_model()
NOMINAL = Nominal(300e6, 0.176, 1.52e-3)


def _same(a, b) -> None:
    for name in ('shape', 'frames', 'tip_position', 'contact_forces', 'field_world',
                 'gradient_world', 'tip_force', 'tip_moment', 'obstacle_forces'):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.converged == b.converged


def _gone(pid: int, timeout: float = 10.0) -> bool:
    """Wait for a process to leave the process table (reaped or not); True once it has."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            with open(f'/proc/{pid}/stat') as f:
                if f.read().rsplit(')', 1)[1].split()[0] == 'Z':
                    return True
        except OSError:
            return True
        time.sleep(0.05)
    return False


def test_lab_truth_in_the_child_is_the_rigs_own_bit_for_bit():
    truth = draw_truth(LabProfile(), 5, NOMINAL, 6, 2)
    cfg = RigConfig(youngs_modulus=truth.youngs_modulus, dipole_moment=truth.dipole_moment,
                    magnet_mass=truth.magnet_mass, magnet_length=truth.magnet_length,
                    dipole_direction=tuple(truth.dipole_direction),
                    linear_density=truth.linear_density,
                    fixture_compliance=truth.fixture_compliance, steps=16)
    coils = truth.coil_model(CFG)       # the Biot–Savart loops with gain errors
    here = SimRig(cfg, coils)
    sequence = [np.array([5.0, -3.0, 2.0, 4.0, -6.0, 1.0]), np.array([-2.0, 4.0, 1.0, 0.0, 3.0,
                                                                      -5.0])]
    with RigProcess(cfg, coils) as child:
        for cur in sequence:            # warm-started from the step before, in both
            there, warm = child.step(cur)
            _same(there, here.step(cur))
            assert warm is None         # no obstacles
        assert there.converged and np.abs(there.contact_forces).max() > 1e-3


def test_obstacle_truth_and_its_warm_start_come_back():
    cfg = RigConfig(contact_arc_lengths=(), steps=16,
                    linear_density=catheter.TUBE_LINEAR_DENSITY)
    bare = SimRig(cfg, COILS)
    p = bare.rest.sample([0.05])[0, 0]
    t = bare.rest.rotations[0, int(np.argmin(np.abs(bare.rest.s - 0.05)))][:, 0]
    cfg = replace(cfg, obstacles=(ob.Ring(p, t, catheter.TUBE_RADIUS + 2e-3),))
    here = SimRig(cfg, COILS)
    here.step(np.zeros(COILS.n_coils))
    cur = CurrentSolver(COILS, 20.0).solve(np.array([0.0, 0.008, 0.0]),
                                           here.R @ here._rest_centre + here.p).currents
    with RigProcess(cfg, COILS) as child:
        child.step(np.zeros(COILS.n_coils))
        there, warm = child.step(cur)
    mine = here.step(cur)
    _same(there, mine)
    assert len(there.obstacle_contacts) == 1 and warm == here.last_obstacle_solve.warm_started
    assert np.array_equal(there.obstacle_arc_lengths, mine.obstacle_arc_lengths)


def test_bad_currents_are_the_rigs_error_and_the_child_goes_on():
    with RigProcess(RigConfig(steps=16), COILS) as child:
        with pytest.raises(ValueError, match='coil currents must be 6 finite values'):
            child.step(np.full(6, np.nan))
        with pytest.raises(ValueError, match='6 finite values'):
            child.step(np.zeros(4))
        truth, _ = child.step(np.zeros(6))
        assert truth.converged and not child.ended


def test_a_child_that_died_is_said_on_every_step():
    child = RigProcess(RigConfig(steps=16), COILS)
    child.step(np.zeros(6))
    os.kill(child.pid, 9)
    for _ in range(2):
        with pytest.raises(RuntimeError, match='physics process ended'):
            child.step(np.ones(6))
    assert 'ended' in child.ended
    child.close()


def test_close_ends_a_child_in_a_solve_and_is_idempotent():
    child = RigProcess(RigConfig(steps=16), COILS)
    child.step(np.zeros(6))
    pid = child.pid
    child._conn.send(np.array([5.0, -3.0, 2.0, 4.0, -6.0, 1.0]))     # a solve under way
    child.close()
    assert _gone(pid) and not child.ended          # closed: not an end to report
    child.close()
    with pytest.raises(RuntimeError, match='closed'):
        child.step(np.zeros(6))
