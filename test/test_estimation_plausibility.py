"""
The estimator session against implausible inputs, without ROS.

Each finite but impossible input (a field or gradient no coil system of this size makes, a tracked
shape beyond the tube's reach, reversed, shuffled, oversized or far from the current estimate, a
stamp far from the clock) is rejected with its reason, nothing is estimated from it, and the next
good input is estimated as if it had never come; the work per input is bounded (a solver time
budget, an oversized shape refused by its count); a fixture is reachable by its held directions.
"""
import json
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import deserialize_message, serialize_message

from msg_adapters import geometry as geo, time as tm
from msg_adapters.estimate import FEED, feed_tracked_shape_cdr
from prb_estimator.cli import api
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.estimation.rejections import Reason, Rejection
from prb_estimator.core.estimation.session import EstimatorSession, SessionEstimate
from prb_estimator.core.estimation.settings import settings_from_values
from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.solvers import TimeBudget, solve
from prb_estimator.ros.bag.replay import load_values

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
P_FIX = np.array([c['position'] for c in SCENARIO['contacts']])
EYE2 = np.stack([np.eye(3)] * 2)
B0, G0 = np.array(SCENARIO['field']), np.reshape(SCENARIO['field_gradient'], (3, 3))
L = SCENARIO['length']
NOW = 1_800_000_000 * 10**9                  # the caller's clock, ns
QUICK = 0.5                                  # s: generous on a loaded machine


def values(**over):
    return load_values(None, {**api.scenario_node_values(SCENARIO), **over})


def session(**over) -> EstimatorSession:
    return EstimatorSession(settings_from_values(values(**over)))


def ready(mode='constraints', **over) -> EstimatorSession:
    """Return a session with the scenario's constraints and gradient taken."""
    ses = session(mode=mode, **over)
    assert ses.on_constraints(P_FIX, EYE2, 'prb_base', 0, 0.0) is None
    assert ses.on_gradient(G0.ravel(), 0, 0.0) is None
    return ses


def estimate(ses, B=B0, stamp=NOW, received=0.0, now=NOW):
    res = ses.on_field(B, 'prb_base', stamp, received, now)
    assert isinstance(res, SessionEstimate), res
    return res.estimate


def reference_shape():
    est, kw = api.scenario_estimator(SCENARIO)
    return est.estimate(**kw).shape_points


def assert_rejected(res, reason, *words):
    assert isinstance(res, Rejection) and res.reason is reason, res
    assert '\n' not in res.text and all(w in res.text for w in words), res.text


def test_an_implausible_field_is_rejected_and_the_next_one_estimated():
    """A field beyond max_field (0.2 T, 1e300 T) gives no estimate; the next good field does."""
    ses, fresh = ready(), ready()
    first = estimate(ses)
    for B in ([0.0, 0.2, 0.0], [1e300, 0.0, 0.0]):
        t0 = time.perf_counter()
        res = ses.on_field(np.array(B), 'prb_base', NOW, 0.0, NOW)
        assert time.perf_counter() - t0 < QUICK
        assert_rejected(res, Reason.IMPLAUSIBLE_FIELD, 'max_field')
        assert res.level == 2 and ses.standing['field'] is res
    assert ses.counters.estimates == 1 and ses.counters.by_reason['implausible_field'] == 2
    again = estimate(ses)
    assert 'field' not in ses.standing
    np.testing.assert_allclose(again.contact_forces, first.contact_forces, atol=1e-9)
    np.testing.assert_allclose(again.contact_forces, estimate(fresh).contact_forces, atol=1e-9)
    # a field of the rig's range is taken
    estimate(ses, B=np.array([0.0, 0.03, -0.01]))


def test_an_implausible_gradient_is_rejected_and_the_previous_one_kept():
    """100 T/m and 1e4 T/m (a 17.6 N and a 1760 N tip force) are refused; G0 stays in use."""
    ses = ready()
    first = estimate(ses)
    for g in (100.0, 1e4):
        res = ses.on_gradient(g * np.eye(3).ravel(), 0, 0.0)
        assert_rejected(res, Reason.IMPLAUSIBLE_GRADIENT, 'max_gradient')
    np.testing.assert_array_equal(ses.gradient, G0)
    e = estimate(ses)
    np.testing.assert_allclose(e.contact_forces, first.contact_forces, atol=1e-9)
    assert np.linalg.norm(e.tip_force) < 0.1
    # 4 T/m, within the limit, is taken
    assert ses.on_gradient(4.0 * np.diag([1.0, -0.5, -0.5]).ravel(), 0, 0.0) is None
    assert 'field_gradient' not in ses.standing


def test_implausible_tracked_shapes_are_rejected_and_the_good_one_kept():
    """
    A shape far from the tube, reversed, shuffled or of 100 000 points is refused.

    The fused estimate goes on from the good shape taken before, exactly as without the refused
    ones, and the refusals are quick.
    """
    P = reference_shape() + np.random.default_rng(0).normal(0.0, 0.1e-3, (25, 3))
    ses, clean = ready('fused'), ready('fused')
    for s in (ses, clean):
        assert s.on_tracked_shape(P, 'prb_base', NOW, 0.0, NOW) is None
    first = estimate(ses)
    np.testing.assert_allclose(first.contact_forces, estimate(clean).contact_forces, atol=1e-12)
    away = P + [0.0, 0.5, 0.0]                                    # 0.5 m beside the tube
    shuffled = P[np.random.default_rng(1).permutation(len(P))]
    if np.linalg.norm(shuffled[0]) > np.linalg.norm(shuffled[-1]):
        shuffled = shuffled[::-1]                                  # not merely reversed
    for bad, words in ((away, ('from the clamp', 'cannot reach')), (P[::-1], ('tip to base',)),
                       (shuffled, ('out of order',)),
                       (np.zeros((100_000, 3)), ('100000 points', 'max_shape_points'))):
        t0 = time.perf_counter()
        res = ses.on_tracked_shape(bad, 'prb_base', NOW, 0.0, NOW)
        assert time.perf_counter() - t0 < QUICK
        assert_rejected(res, Reason.IMPLAUSIBLE_TRACKED_SHAPE, *words)
        assert ses.tracked is not None and len(ses.tracked) == len(P)
    assert ses.counters.accepted['tracker/shape'] == 1
    np.testing.assert_allclose(estimate(ses).contact_forces, estimate(clean).contact_forces,
                               rtol=0, atol=1e-9)
    # a good shape again is taken
    assert ses.on_tracked_shape(P, 'prb_base', NOW, 0.0, NOW) is None
    assert 'tracker/shape' not in ses.standing


def test_a_shape_far_from_the_current_estimate_is_rejected_until_that_is_old():
    """
    A shape 40 mm RMS from the current estimate (about 80 sigmas) is refused.

    Once no estimate has been made for tracked_shape_timeout it is no reference: taken then.
    """
    P = reference_shape()
    ses = ready('fused', tracked_shape_timeout=0.5)
    assert ses.on_tracked_shape(P, 'prb_base', NOW, 10.0, NOW) is None
    estimate(ses, received=10.1)
    moved = P + [0.0, 0.0, 0.04]
    res = ses.on_tracked_shape(moved, 'prb_base', NOW, 10.2, NOW)
    assert_rejected(res, Reason.IMPLAUSIBLE_TRACKED_SHAPE, 'current estimate', 'sigmas')
    assert ses.on_tracked_shape(moved, 'prb_base', NOW, 10.7, NOW) is None


def test_the_fused_registration_is_applied_before_the_comparison():
    """A shape offset by what tracked_shape_offset corrects is near the estimate: taken."""
    P = reference_shape()
    ses = ready('fused', tracked_shape_offset=[0.0, 0.0, 0.03])
    assert ses.on_tracked_shape(P - [0.0, 0.0, 0.03], 'prb_base', NOW, 0.0, NOW) is None
    estimate(ses)
    assert ses.on_tracked_shape(P - [0.0, 0.0, 0.03], 'prb_base', NOW, 0.0, NOW) is None


def test_stamps_outside_the_window_are_rejected():
    """A field or shape 1e8 s behind or 1e6 s ahead of `now` is refused; None or 0: no clock."""
    ses = ready('fused')
    P = reference_shape()
    for stamp, words in ((NOW - 10**8 * 10**9, ('behind', 'max_stamp_age')),
                         (NOW + 10**6 * 10**9, ('ahead', 'max_stamp_lead')),
                         (NOW - 11 * 10**9, ('behind',)), (NOW + 2 * 10**9, ('ahead',))):
        assert_rejected(ses.on_field(B0, 'prb_base', stamp, 0.0, NOW),
                        Reason.STAMP_OUT_OF_WINDOW, *words)
        assert_rejected(ses.on_tracked_shape(P, 'prb_base', stamp, 0.0, NOW),
                        Reason.STAMP_OUT_OF_WINDOW, *words)
    assert ses.counters.estimates == 0 and ses.tracked is None
    assert ses.on_tracked_shape(P, 'prb_base', NOW - 9 * 10**9, 0.0, NOW) is None
    estimate(ses, stamp=NOW + 10**9 // 2)
    estimate(ses, stamp=5, now=None)                      # no clock given: not checked
    estimate(ses, stamp=5, now=0)                         # a sim clock before its first /clock
    off = ready(max_stamp_age=0.0, max_stamp_lead=0.0)     # 0: not checked
    estimate(off, stamp=NOW - 10**8 * 10**9)


def test_limits_of_zero_are_not_checked():
    ses = ready(max_field=0.0, max_gradient=0.0)
    assert ses.on_gradient(100.0 * np.eye(3).ravel(), 0, 0.0) is None
    estimate(ses, B=np.array([0.0, 0.2, 0.0]))


def test_a_fixture_beyond_its_arc_length_along_its_free_axis_is_reachable():
    """
    Positions only: fixture 2 measured 0.2 mm beyond its arc length along x is taken.

    Only its held directions (the pose's y and z) constrain the tube: the estimate equals that
    of the fixture at the scenario's position. Across the free axis the arc length is the limit.
    """
    ref = ready()
    beyond = P_FIX.copy()
    beyond[1, 0] = SCENARIO['contacts'][1]['arc_length'] + 0.2e-3
    assert np.linalg.norm(beyond[1]) > SCENARIO['contacts'][1]['arc_length']
    ses = session()
    assert ses.on_constraints(beyond, EYE2, 'prb_base', 0, 0.0) is None
    ses.on_gradient(G0.ravel())
    np.testing.assert_allclose(estimate(ses).contact_forces, estimate(ref).contact_forces,
                               rtol=0, atol=1e-9)
    # the estimator itself takes it too
    est, kw = api.scenario_estimator(SCENARIO)
    kw['contacts'] = list(beyond)
    assert FixtureForceEstimator(est.config).estimate(**kw).converged
    # held across the free axis beyond the arc length: unreachable
    across = P_FIX.copy()
    across[0] = [0.0, 0.031, 0.0]
    assert_rejected(ses.on_constraints(across, EYE2, 'prb_base', 0, 0.0), Reason.BAD_CONSTRAINTS,
                    'across its free axis', 'unreachable')
    # turned a quarter about z, the fixture holds the base's x: 0.2 mm beyond along it is too far
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert_rejected(ses.on_constraints(beyond, np.stack([np.eye(3), quarter]), 'prb_base', 0,
                                       0.0), Reason.BAD_CONSTRAINTS, 'fixture 2', 'unreachable')
    # far beyond along the free axis (three times the arc length): no measurement of it
    assert_rejected(ses.on_constraints(P_FIX * 3, EYE2, 'prb_base', 0, 0.0),
                    Reason.BAD_CONSTRAINTS, 'max_extent', 'unreachable')


def test_a_budget_bounds_the_work_of_an_estimate():
    """
    An estimate that runs out of solver_time_budget is given up with its reason.

    The next field is estimated as usual once the budget allows it.
    """
    ses = ready(solver_time_budget=1e-9)
    res = ses.on_field(B0, 'prb_base', NOW, 0.0, NOW)
    assert_rejected(res, Reason.SOLVER_BUDGET, 'solver_time_budget')
    assert res.estimate is not None and not res.estimate.converged
    assert ses.counters.estimates == 0
    ses.reconfigure(settings_from_values(values()))
    estimate(ses)


def test_a_budget_stops_a_solve_that_would_take_seconds():
    """Loads of a 1e300 T field: the solvers stop at the budget and report no convergence."""
    est, kw = api.scenario_estimator(SCENARIO)
    chain = Chain(est.config.params, est.config.segment_lengths, est.config.rod.EI)
    loads = est.loads(kw['contacts'], field=[0.0, 1e300, 0.0], gradient=np.zeros((3, 3)))
    t0 = time.perf_counter()
    with np.errstate(all='ignore'), TimeBudget(0.05) as budget:
        sol = solve(chain, loads)
    assert time.perf_counter() - t0 < QUICK and budget.expired and not sol.converged[0]
    with TimeBudget(10.0) as budget:
        sol = solve(chain, est.loads(kw['contacts'], field=B0, gradient=G0))
    assert sol.converged[0] and not budget.expired


def test_the_feed_counts_poses_before_it_converts_them():
    """An oversized Path is refused by its count: neither its poses nor its bytes are read."""
    ses = ready('fused')
    huge = SimpleNamespace(header=SimpleNamespace(stamp=tm.ns_to_stamp(NOW), frame_id=''),
                           poses=[None] * 100_000)
    t0 = time.perf_counter()
    assert_rejected(FEED['tracker/shape'](ses, huge, 0.0, NOW),
                    Reason.IMPLAUSIBLE_TRACKED_SHAPE, 'max_shape_points')
    raw = path_bytes(100_001)
    assert_rejected(feed_tracked_shape_cdr(ses, raw, 0.0, NOW),
                    Reason.IMPLAUSIBLE_TRACKED_SHAPE, '100001 points')
    assert time.perf_counter() - t0 < QUICK
    P = reference_shape()
    good = geo.np_to_path(P, np.stack([np.eye(3)] * len(P)), tm.ns_to_stamp(NOW), 'prb_base')
    assert feed_tracked_shape_cdr(ses, serialize_message(good), 0.0, NOW) is None
    np.testing.assert_array_equal(ses.tracked, P)


def path_bytes(n: int, stamp_ns: int = NOW) -> bytes:
    """
    Return a serialized nav_msgs/Path of n (odd) poses at the origin, made without n messages.

    Its bytes are those of a 1-pose Path and pairs of the next two poses (a pair is 8-aligned
    wherever it starts, one pose need not be), the count set in place; equal to a Path built
    pose by pose as a message (CDR's padding bytes are not defined).
    """
    def raw(k):
        return bytes(serialize_message(geo.np_to_path(
            np.zeros((k, 3)), np.stack([np.eye(3)] * k), tm.ns_to_stamp(stamp_ns), 'prb_base')))

    def made(k):
        at = 4 + ((12 + len('prb_base') + 1 + 3) & ~3)            # the sequence length
        return one[:at] + k.to_bytes(4, 'little') + one[at + 4:] + pair * ((k - 1) // 2)
    one = raw(1)
    pair = raw(3)[len(one):]
    assert deserialize_message(made(5), PathMsg) == deserialize_message(raw(5), PathMsg)
    return made(n)
