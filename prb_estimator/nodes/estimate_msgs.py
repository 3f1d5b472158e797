"""What estimator_node builds, shared with the offline replay (prb_estimator.bag.replay): the
LiveEstimator from the node's parameter values, and the messages of one estimate. Keeping both
here is what makes a replayed bag hold exactly the messages the live node would publish."""
from __future__ import annotations

import numpy as np

from msg_adapters import geometry as geo, magnetic as mag, markers
from prb_estimator.live import BASE_FRAME, BasePose, LiveEstimator, config_from_values
from prb_estimator.model.equilibrium import SolverOptions
from prb_estimator.nodes.common import ParameterError

MARKERS_TOPIC = 'prb/markers'


def contact_topic(i: int) -> str:
    """Topic of contact i (1-based, base to tip)."""
    return f'prb/contact_{i}/wrench'


def covariance_topic(i: int) -> str:
    """Force covariance of contact i (fused mode): 9 values, row-major, N², prb_base."""
    return f'prb/contact_{i}/force_covariance'


def build_live(values: dict) -> LiveEstimator:
    """LiveEstimator from estimator_node parameter values; ParameterError with the reason if
    they make no valid model."""
    try:
        p, R = geo.pose7_to_np(values['base_pose'])
        cfg = config_from_values(values, BasePose(p, R))
    except ValueError as exc:
        raise ParameterError(str(exc)) from exc
    opts = SolverOptions(tol=float(values['solver_tolerance']), max_iter=int(values['solver_max_iterations']))
    try:
        return LiveEstimator(cfg, BasePose(p, R), opts, mode=values['mode'],
                             constraint_sigma=float(values.get('constraint_sigma', 0.2e-3)),
                             shape_sigma=float(values.get('shape_sigma', 0.1e-3)))
    except ValueError as exc:
        raise ParameterError(str(exc)) from exc


def estimate_messages(stamp, est, live: LiveEstimator, force_scale: float, markers_too: bool = True,
                      reuse_path=None) -> list:
    """[(relative topic, message)] of one converged estimate, in publishing order: the contact
    wrenches (force the fixture exerts on the manipulator, prb_base), tip wrench, tip pose,
    shape and (if asked) the markers. All carry the field's stamp. `reuse_path`: a Path message
    to refill (see msg_adapters.geometry.np_to_path)."""
    f = BASE_FRAME
    n_fix = len(est.contact_forces)
    zero = np.zeros(3)
    out = [(contact_topic(k + 1), geo.wrench_stamped(est.contact_forces[k], zero, stamp, f)) for k in range(n_fix)]
    cov = getattr(est, 'force_covariance', None)            # fused estimates only
    if cov is not None:         # Float64MultiArray has no header: published right after its wrench
        out += [(covariance_topic(k + 1), mag.np_to_matrix3(cov[k], 'F_i', 'F_j')) for k in range(n_fix)]
    out.append(('prb/tip_wrench', geo.wrench_stamped(est.tip_force, est.tip_moment, stamp, f)))
    out.append(('prb/tip_pose', geo.pose_stamped(est.tip_position, est.tip_rotation, stamp, f)))
    out.append(('prb/shape', geo.np_to_path(est.shape_points, est.shape_frames, stamp, f, reuse=reuse_path)))
    if markers_too:
        pts = [est.joint_positions[live.estimator.chain.load_point_index[k]] for k in range(n_fix)]
        out.append((MARKERS_TOPIC, markers.shape_markers(
            stamp, f, shape=est.shape_points, joints=est.joint_positions,
            forces=list(zip(pts, est.contact_forces[:n_fix])), force_scale=force_scale,
            force_covariances=None if cov is None else cov[:n_fix])))
    return out
