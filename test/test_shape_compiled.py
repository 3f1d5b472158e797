"""
The compiled shape kernel and its switch.

ChainShape's compiled kernel (prb_estimator.core.kernels.shape) gives the pure path's points,
frames and quaternions; the pure path runs where PRB_ESTIMATOR_KERNELS=pure, under
compiled.forced(False) and where numba does not import.
"""
from pathlib import Path

import numpy as np
import pytest

from prb_estimator.core import compiled
from prb_estimator.core.model import shape
from prb_estimator.core.screw import quaternion_to_rotation, rotation_to_quaternion

ROOT = Path(__file__).resolve().parent.parent
RNG = np.random.default_rng(29)
needs_numba = pytest.mark.skipif(not compiled.available(), reason='numba does not import here')


def _chain(theta, links, base=None):
    """Joints of a chain bent by `theta` about alternating z and y, links long (m)."""
    R, p, pts = np.eye(3), np.zeros(3), [np.zeros(3)]
    for k, (a, ln) in enumerate(zip(np.r_[0.0, theta], links)):
        c, s = np.cos(a), np.sin(a)
        turn = [[c, -s, 0], [s, c, 0], [0, 0, 1]] if k % 2 else [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        R = R @ np.array(turn)
        p = p + ln * R[:, 0]
        pts.append(p)
    pts = np.array(pts)
    return pts if base is None else pts @ base.T


def _pair(knots, n, base):
    with compiled.forced(True):
        fast = shape.ChainShape(knots, n, base)
    with compiled.forced(False):
        pure = shape.ChainShape(knots, n, base)
    return fast, pure


@needs_numba
@pytest.mark.parametrize('n', [2, 25, 41])
def test_compiled_chain_shape_gives_the_pure_points_frames_and_quaternions(n):
    for trial in range(20):
        m = int(RNG.integers(1, 15))
        links = RNG.uniform(0.002, 0.02, m)
        base = None if trial % 4 == 0 else quaternion_to_rotation(RNG.normal(size=4))
        fast, pure = _pair(np.r_[0.0, np.cumsum(links)], n, base)
        assert fast.compiled and not pure.compiled
        joints = _chain(RNG.uniform(-0.8, 0.8, m - 1), links, base)
        tip = quaternion_to_rotation(RNG.normal(size=4))
        P, R, Q = fast.poses(joints, tip)
        Pp, Rp, Qp = pure.poses(joints, tip)
        assert P.shape == (n, 3) and R.shape == (n, 3, 3) and Q.shape == (n + 1, 4)
        np.testing.assert_allclose(P, Pp, rtol=0, atol=1e-14)
        np.testing.assert_allclose(R, Rp, rtol=0, atol=1e-12)
        np.testing.assert_allclose(Q, Qp, rtol=0, atol=1e-12)
        # the quaternions are those of its own frames (and of the tip)
        np.testing.assert_allclose(
            Q, rotation_to_quaternion(np.concatenate([tip[None], R])), rtol=0, atol=1e-15)
        for got, want in zip(fast(joints), pure(joints)):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


@needs_numba
def test_compiled_quaternions_of_half_turns_and_ties():
    from prb_estimator.core.kernels import shape as kernel
    R = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
         np.diag([-1.0, -1.0, 1.0]), quaternion_to_rotation(np.array([1.0, 1.0, 0.0, 0.0])),
         *quaternion_to_rotation(RNG.normal(size=(200, 4)))]
    R = np.array(R)
    Q = kernel.frame_quaternions(R[0], R[1:])
    np.testing.assert_allclose(Q, rotation_to_quaternion(R), rtol=0, atol=1e-15)
    assert np.all(Q[:, 3] >= 0)


@needs_numba
def test_compiled_chain_shape_takes_any_float_layout_and_refuses_a_misfit():
    links = np.full(6, 0.01)
    fast, pure = _pair(np.r_[0.0, np.cumsum(links)], 25, None)
    joints = _chain(RNG.uniform(-0.5, 0.5, 5), links)
    want = pure.poses(joints, np.eye(3))
    strided = np.asfortranarray(joints)
    frozen = joints.copy()
    frozen.flags.writeable = False
    for j in (strided, frozen, joints.tolist()):
        for got, ref in zip(fast.poses(j, np.eye(3)), want):
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    mm = np.round(joints * 1e3).astype(int)         # integers (mm): converted
    for got, ref in zip(fast.poses(mm, np.eye(3)), pure.poses(mm, np.eye(3))):
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    with pytest.raises(ValueError):
        fast.poses(joints[:-1], np.eye(3))
    with pytest.raises(ValueError):
        fast.poses(joints, np.eye(2))


def test_the_pure_path_is_used_when_asked(monkeypatch):
    from msg_adapters.estimate import EstimateMessages
    knots = np.r_[0.0, np.cumsum(np.full(4, 0.01))]
    with compiled.forced(False):
        assert not shape.ChainShape(knots).compiled and not EstimateMessages().compiled
    monkeypatch.setenv(compiled.ENV, 'pure')
    assert not compiled.active()
    assert not shape.ChainShape(knots).compiled and not EstimateMessages().compiled
    monkeypatch.setenv(compiled.ENV, 'compiled')
    assert shape.ChainShape(knots).compiled == compiled.available()
    assert EstimateMessages().compiled == compiled.available()


def test_shape_and_messages_run_pure_without_numba(monkeypatch):
    # numba not importing: the pure path; and no module of the path imports it (or a kernel
    # module) but under compiled.active()
    import ast
    from msg_adapters.estimate import EstimateMessages
    monkeypatch.delenv(compiled.ENV, raising=False)
    monkeypatch.setattr(compiled, '_available', False)
    monkeypatch.setattr(compiled, '_why_not', 'numba unavailable (ImportError: planted)')
    cs = shape.ChainShape(np.r_[0.0, 0.01, 0.02], 25)
    P, R, Q = cs.poses(np.array([[0.0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]]), np.eye(3))
    assert not cs.compiled and not EstimateMessages().compiled and Q.shape == (26, 4)
    assert 'planted' in compiled.describe()
    for path in ('prb_estimator/core/model/shape.py', 'msg_adapters/estimate.py',
                 'msg_adapters/serialized.py'):
        tree = ast.parse((ROOT / path).read_text())
        guarded = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                   and ('compiled.active' in ast.unparse(node.test)
                        or 'self._compiled' in ast.unparse(node.test))   # chosen at build
                   for n in ast.walk(node)}
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in guarded:
                names = [getattr(node, 'module', None) or ''] + [a.name for a in node.names]
                assert not any(n.split('.')[0] == 'numba' or 'kernels' in n for n in names), \
                    (path, ast.unparse(node))
