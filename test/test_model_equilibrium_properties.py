"""
Property tests (hypothesis) of the PRB model's two code paths.

The scalar residual (Equilibrium.residual_scalar, plain floats, the warm solver's hot path) against
the batched one (Equilibrium.evaluate), and the plain-float forward kinematics
(Chain.forward_kinematics_floats, forward_kinematics_one) against the batched numpy one
(Chain.forward_kinematics), with fixtures and the magnetic tip, for random joint angles, reactions,
loads, link counts and base poses.
"""
import numpy as np
from hypothesis import given, settings, strategies as st

from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.loads import Fixture, Loads, MagneticTip
from prb_estimator.core.model.params import PRBParams
from prb_estimator.core.screw import exp_so3


def _vec(rng, n, scale):
    return rng.uniform(-scale, scale, n)


@st.composite
def cases(draw):
    """
    Draw a chain, joint angles, fixture reactions and loads.

    A chain (2–3 segments of 3–5 links, a tilted shifted base), joint angles, fixture reactions
    and loads: point forces/moments, a magnet with a tilted dipole, field and gradient.
    """
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    nl, m = draw(st.integers(3, 5)), draw(st.integers(2, 3))
    g = rng.uniform(0.5, 1.5, nl)
    params = PRBParams(
        tuple(g / g.sum()), tuple(rng.uniform(1, 6, nl - 1)), tuple(rng.uniform(1, 6, nl - 1))
    )
    chain = Chain(params, rng.uniform(0.02, 0.04, m), 2e-4, base_position=_vec(rng, 3, 0.05),
                  base_rotation=exp_so3(_vec(rng, 3, np.pi)))
    theta = _vec(rng, chain.n_dof, 0.6)
    n_fix = draw(st.integers(0, m - 1))
    d = _vec(rng, 3, 1.0)
    mag = MagneticTip(
        _vec(rng, 3, 0.02),
        _vec(rng, 9, 0.2).reshape(3, 3),
        0.176,
        1.5e-3,
        _vec(rng, 3, 10.0),
        direction=tuple(d / np.linalg.norm(d)),
    )
    fixtures = [
        Fixture(k, _vec(rng, 3, 0.05), np.linalg.qr(rng.normal(size=(3, 3)))[0][:, :2])
        for k in range(n_fix)
    ]
    loads = Loads(
        forces=_vec(rng, 3 * m, 5e-3).reshape(m, 3),
        moments=_vec(rng, 3 * m, 2e-4).reshape(m, 3),
        magnet=mag if draw(st.booleans()) else None,
        fixtures=fixtures,
    )
    lam = _vec(rng, 2 * n_fix, 5e-3)
    return chain, loads, np.concatenate([theta, lam])


@settings(max_examples=60, deadline=None)
@given(cases())
def test_scalar_and_batched_residuals_agree(case):
    chain, loads, x = case
    eq = Equilibrium(chain, loads)
    z = x / eq.col_scale
    r_b, _, kin, F, M = eq.evaluate(z[None], jacobian=False)
    r_s, (pts, axes, origins, frames), Ft, Mt = eq.residual_scalar(z.tolist())
    np.testing.assert_allclose(r_s, r_b[0], rtol=1e-10, atol=1e-12)
    # the tip load, magnet included
    np.testing.assert_allclose(Ft, F[0, -1], rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(Mt, M[0, -1], rtol=1e-10, atol=1e-15)
    # the batched path proper (B > 1: Chain.forward_kinematics, B = 1: forward_kinematics_one):
    # same residual
    r2, J2, *_ = eq.evaluate(np.stack([z, z]))
    r1, J1, *_ = eq.evaluate(z[None])
    np.testing.assert_allclose(r2, np.vstack([r1, r1]), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(J2, np.concatenate([J1, J1]), rtol=1e-9, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(cases())
def test_both_kinematics_paths_agree(case):
    chain, _, x = case
    theta = x[:chain.n_dof]
    kb = chain.forward_kinematics(np.stack([theta, -theta]))
    ks = chain.forward_kinematics_one(theta)
    for name in ('joints', 'axes', 'origins', 'load_points', 'load_frames', 'link_frames'):
        np.testing.assert_allclose(
            getattr(ks, name)[0], getattr(kb, name)[0], rtol=0, atol=1e-14, err_msg=name
        )
    np.testing.assert_allclose(
        chain.forward_kinematics_one(-theta).joints[0], kb.joints[1], rtol=0, atol=1e-14
    )
    # frames are rotations, links have their lengths, and the space Jacobian is the adjoint
    # construction
    R = kb.link_frames[0]
    np.testing.assert_allclose(
        np.einsum('nji,njk->nik', R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(kb.joints[0], axis=0), axis=1), chain.link_len, rtol=1e-12
    )
    np.testing.assert_allclose(
        chain.space_jacobian(ks)[0], chain.space_jacobian_adjoint(theta), atol=1e-12
    )
