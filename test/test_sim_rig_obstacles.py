"""The simulated rig with rigid obstacles: contacts, force balance, warm start, seeded layouts."""
from dataclasses import replace

import numpy as np
import pytest

from prb_estimator.core.coils.inverse import CurrentSolver
from prb_estimator.core.coils.model import load_coil_config
from prb_estimator.core.model import catheter
from prb_estimator.core.rod import obstacles as ob
from prb_estimator.core.sim import obstacle_layout as lay
from prb_estimator.core.sim.rig import RigConfig, SimRig

COILS = load_coil_config().dipole_model()
# no fixtures: the tube swings freely into the obstacles; the tube's own weight on
CFG = RigConfig(contact_arc_lengths=(), steps=16, linear_density=catheter.TUBE_LINEAR_DENSITY)
R = catheter.TUBE_RADIUS


def _ring_rig(s=0.05, clearance=2e-3):
    """Return a rig with one ring centred on the tube at rest at arc length s."""
    bare = SimRig(CFG, COILS)
    p = bare.rest.sample([s])[0, 0]
    t = bare.rest.rotations[0, int(np.argmin(np.abs(bare.rest.s - s)))][:, 0]
    ring = ob.Ring(p, t, R + clearance)
    return SimRig(replace(CFG, obstacles=(ring,)), COILS), ring


def _currents(rig, field_world):
    tip = rig.truth.tip_position if rig.truth is not None else rig._rest_centre
    return CurrentSolver(COILS, 20.0).solve(np.asarray(field_world, float),
                                            rig.R @ tip + rig.p).currents


def test_ring_rig_contact_gap_normal_and_force_balance():
    rig, ring = _ring_rig()
    rest = rig.step(np.zeros(COILS.n_coils))
    assert rest.converged and rest.obstacle_contacts == ()
    assert rest.obstacle_forces.shape == (0, 3)
    t = rig.step(_currents(rig, [0.0, 0.008, 0.0]))     # bends the tube across into the rim
    assert t.converged and len(t.obstacle_contacts) == 1
    c = t.obstacle_contacts[0]
    assert abs(c.gap) <= ob.GAP_TOL
    assert 0.045 < c.arc_length < 0.055
    assert 5e-3 < c.magnitude < 0.08                      # measured ~25 mN
    n = ring.gradient(c.point)
    assert np.allclose(c.force, c.magnitude * n, atol=1e-9)     # frictionless: along the normal
    assert np.allclose(t.obstacle_points[0], c.point) and t.obstacle_arc_lengths[0] == c.arc_length
    # the clamp's reaction balances every load: tip load, obstacle contact, the tube's weight
    sol = rig.last_obstacle_solve.solution
    weight = CFG.linear_density * rig.flex_length * rig.g_base
    total = sol.base_force[0] + t.tip_force + t.obstacle_forces.sum(axis=0) + weight
    assert np.linalg.norm(total) < 1e-7 * np.linalg.norm(t.tip_force)
    # the shape published is the solved one and clear of the ring
    assert ring.gap(t.shape[t.shape[:, 0] < rig.flex_length], R).min() >= -ob.GAP_TOL


def test_field_at_the_solved_magnet_with_obstacles():
    rig, _ = _ring_rig()
    t = rig.step(_currents(rig, [0.0, 0.0, 0.008]))
    assert t.converged
    B, G = rig.field_at(rig._centre(rig.last_obstacle_solve.solution))
    assert np.allclose(t.field_world, B) and np.allclose(t.gradient_world, G)


def test_warm_start_matches_the_cold_ramp():
    rig, ring = _ring_rig()
    rig.step(_currents(rig, [0.0, 0.007, 0.002]))
    first = rig.last_obstacle_solve
    B, G = rig._field_fn(rig._centre(first.solution)[None])
    B2 = B[0] * 1.05
    kw = dict(tube_radius=R, rod_tol=CFG.tol, **rig.loads(B2, G[0]))
    cold = ob.solve_with_obstacles(rig.rod, [ring], **kw)
    warm = ob.solve_with_obstacles(rig.rod, [ring], warm_start=first, **kw)
    assert cold.converged and warm.converged
    assert warm.warm_started and not cold.warm_started and warm.stages == 1
    assert warm.n_contacts == cold.n_contacts == 1
    assert np.allclose(warm.arc_lengths, cold.arc_lengths, atol=2e-6)
    assert np.allclose(warm.forces, cold.forces, atol=2e-6)
    assert np.allclose(warm.solution.positions, cold.solution.positions, atol=1e-6)
    assert warm.rod_solves < cold.rod_solves


def test_warm_start_that_fails_falls_back_to_the_ramp():
    rig, ring = _ring_rig()
    rig.step(_currents(rig, [0.0, 0.008, 0.0]))
    first = rig.last_obstacle_solve
    # the field turned to the other side: the warm contact is on the wrong side of the rim
    kw = dict(tube_radius=R, rod_tol=CFG.tol, **rig.loads([0.0, -0.008, 0.0], np.zeros((3, 3))))
    cold = ob.solve_with_obstacles(rig.rod, [ring], **kw)
    warm = ob.solve_with_obstacles(rig.rod, [ring], warm_start=first, **kw)
    assert cold.converged and warm.converged
    assert np.allclose(warm.forces, cold.forces, atol=2e-6)
    assert np.allclose(warm.solution.positions, cold.solution.positions, atol=1e-6)


def test_rig_without_obstacles_has_no_obstacle_contacts():
    rig = SimRig(CFG, COILS)
    for b in (0.002, 0.004, 0.006):     # the free rig's fixed-point passes take small steps
        t = rig.step(_currents(rig, [0.0, b, 0.0]))
    assert t.converged and t.obstacle_contacts == ()
    assert not hasattr(rig, 'last_obstacle_solve')


def test_contact_sequence_ramps_turns_and_releases():
    seq = lay.contact_sequence(n=60, b=0.008, ramp=6)
    B = np.array([st.field for st in seq])
    assert len(seq) == 60 and np.all(np.array([st.force for st in seq]) == 0)
    mag = np.linalg.norm(B, axis=1)
    assert mag[-1] == 0 and mag.max() == pytest.approx(0.008)
    assert np.all(np.diff(mag[:7]) > 0)
    beta = np.unwrap(np.arctan2(B[6:54, 2], B[6:54, 1]))
    assert beta[-1] - beta[0] == pytest.approx(2 * np.pi, abs=0.05)


@pytest.mark.parametrize('seed,kind', [(1, 'rings'), (3, 'wall'), (2, 'mixed')])
def test_layout_gives_contacts_for_part_of_its_sequence(seed, kind):
    bare = SimRig(CFG, COILS)
    layout = lay.place_obstacles(bare, seed, kind)
    if kind == 'wall':          # the same seed, the same obstacles
        again = lay.place_obstacles(bare, seed, kind)
        assert [o.to_dict() for o in again.obstacles] == [o.to_dict() for o in layout.obstacles]
    n = {'rings': 2, 'wall': 1, 'mixed': 2}[kind]
    assert len(layout.obstacles) == n
    assert 0.15 <= layout.contact_share <= 0.85
    assert layout.counts[-1] == 0                                 # free at zero field
    assert np.all(layout.per_obstacle >= 0.008) and layout.forces.max() <= 0.040
    rings = [o for o in layout.obstacles if isinstance(o, ob.Ring)]
    s = [a for a, k in zip(layout.info['design_arcs'], layout.info['kinds']) if k == 'ring']
    assert all(0.015 <= a <= 0.072 for a in s)
    if len(s) == 2:
        assert abs(s[1] - s[0]) >= 0.015
    # the tube at rest is threaded through the rings, clear of every obstacle
    P = bare.rest.sample(np.linspace(0.0, bare.flex_length, 200))[0]
    assert min(o.gap(P, R).min() for o in layout.obstacles) >= 0.3e-3 - 1e-9
    for ring in rings:
        q = P - ring.centre
        h = q @ ring.axis
        k = int(np.argmin(np.abs(h)))
        assert np.linalg.norm(q[k] - h[k] * ring.axis) < ring.inner_radius


def test_layout_refuses_unknown_kinds():
    bare = SimRig(CFG, COILS)
    with pytest.raises(ValueError):
        lay.place_obstacles(bare, 1, 'tunnel')
    with pytest.raises(ValueError):
        lay.place_obstacles(bare, 1, 'rings', count=3)


def test_rig_refuses_an_obstacle_the_tube_rests_in():
    bare = SimRig(CFG, COILS)
    p = bare.rest.sample([0.04])[0, 0]
    with pytest.raises(ValueError):
        SimRig(replace(CFG, obstacles=(ob.Wall(p + [0, 0, 0.0005], [0.0, 0.0, -1.0]),)), COILS)
