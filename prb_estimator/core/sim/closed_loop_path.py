"""
The target path of the closed-loop scenario, pure numpy.

The target steps from the rest position to the first point of a circle, then moves around the
circle. The circle lies in a y–z plane of `prb_base`; its x coordinate is put on the model's
reachable surface (a field alone moves the tip on a surface, see
prb_estimator.core.control.tip), so every target point is reachable by the controller's model.
"""
from __future__ import annotations

import numpy as np

from prb_estimator.core.model import catheter

FIXTURE_ARCS = catheter.CONTACT_ARC_LENGTHS    # m, the fixtures' arc lengths (as the demo)


def rest_fixtures() -> list[np.ndarray]:
    """
    Return where the nominal rod rests at zero field at FIXTURE_ARCS (prb_base).

    That is where the simulated lab puts its fixtures (the controller itself takes them from
    `constraints`).
    """
    from prb_estimator.core.rod import cosserat
    rod = cosserat.Rod(catheter.LENGTH, catheter.YOUNGS_MODULUS, catheter.SECOND_MOMENT)
    rest = cosserat.solve(rod, tip_mass=catheter.MAGNET_MASS, gravity=catheter.GRAVITY)
    return list(rest.sample(FIXTURE_ARCS)[0])


def model_statics(prb_set: str = 'table1', fixtures: bool = False):
    """
    Return the controller's model of the manipulator (prb_base, as in tip_controller.yaml).

    Free, or with the fixtures where the rod rests.
    """
    from prb_estimator.core.control.tip import TipStatics
    from prb_estimator.core.estimation.config import ManipulatorConfig
    from prb_estimator.core.model.params import NAMED, RodSpec
    rod = RodSpec(catheter.LENGTH, catheter.YOUNGS_MODULUS, catheter.SECOND_MOMENT)
    cfg = ManipulatorConfig(rod, NAMED[prb_set], FIXTURE_ARCS if fixtures else (),
                            catheter.DIPOLE_MOMENT, catheter.MAGNET_MASS, catheter.GRAVITY)
    return TipStatics(cfg, rest_fixtures() if fixtures else ())


def circle_path(radius: float, center, n: int = 120, prb_set: str = 'table1',
                b_max: float = 0.02, fixtures: bool = False):
    """
    Return n points (n, 3) of the circle with x on the model's reachable surface.

    The circle is (y, z) = center + r (cos φ, sin φ), φ = 2π k/n. Raises ValueError if a point
    needs more than b_max.
    """
    from prb_estimator.core.control.tip import inverse_statics
    st = model_statics(prb_set, fixtures)
    pts, B = [], None
    for phi in np.linspace(0.0, 2 * np.pi, n, endpoint=False):
        y, z = center[0] + radius * np.cos(phi), center[1] + radius * np.sin(phi)
        res = inverse_statics(st, np.array([0.08, y, z]), b_max, weights=(0.0, 1.0, 1.0),
                              field0=B, tolerance=1e-6)
        if not res.reachable:
            raise ValueError(f'circle point (y, z) = ({y:.4f}, {z:.4f}) m is not reachable: '
                             f'{res.message}')
        B = res.field
        pts.append(res.tip)
    return np.array(pts)


class Target:
    """The target over time: the circle's first point until t_circle, then around the circle."""

    def __init__(self, path: np.ndarray, t_circle: float, period: float):
        self.path, self.t_circle, self.period = path, t_circle, period
        n = len(path)
        self._phi = np.linspace(0.0, 1.0, n + 1)
        self._ext = np.vstack([path, path[:1]])

    def __call__(self, t):
        """Return the target points (len(t), 3) at the times t (s)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        u = np.clip(t - self.t_circle, 0.0, None) / self.period % 1.0
        return np.stack([np.interp(u, self._phi, self._ext[:, k]) for k in range(3)], axis=-1)
