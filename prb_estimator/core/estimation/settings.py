"""The estimator session's settings, from estimator_node parameter values."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from prb_estimator.core.estimation.config import ManipulatorConfig, config_from_values
from prb_estimator.core.estimation.frames import BasePose
from prb_estimator.core.estimation.modes import MODES
from prb_estimator.core.estimation.plausibility import SOLVER_TIME_BUDGET, PlausibilityLimits
from prb_estimator.core.model.solvers import SolverOptions


@dataclass(frozen=True)
class SessionSettings:
    """Everything the session needs from the node's parameters."""

    config: ManipulatorConfig
    base: BasePose = field(default_factory=BasePose)
    options: SolverOptions | None = None
    mode: str = 'constraints'
    tracked_shape_timeout: float = 0.5       # s (receipt time)
    # the parameter values they came from
    values: dict = field(default_factory=dict, compare=False)
    limits: PlausibilityLimits = field(default_factory=PlausibilityLimits)
    time_budget: float = SOLVER_TIME_BUDGET    # s of wall time per estimate (0: none)

    def __post_init__(self):
        if not (math.isfinite(self.time_budget) and self.time_budget >= 0):
            raise ValueError(
                f'solver_time_budget must be finite and ≥ 0 (0: none), got {self.time_budget}'
            )
        if self.mode not in MODES:
            raise ValueError(f'mode must be one of {tuple(MODES)}, got {self.mode!r}')
        MODES[self.mode].check(self)


def settings_from_values(values: dict) -> SessionSettings:
    """
    Return the SessionSettings of estimator_node parameter values.

    ValueError with the reason if they make no valid model.
    """
    base = BasePose.from_pose7(values['base_pose'])
    opts = SolverOptions(
        tol=float(values['solver_tolerance']), max_iter=int(values['solver_max_iterations'])
    )
    # max_contacts > 0: contacts of unknown location, found in the tracked shape
    mode = 'contact_search' if int(values.get('max_contacts', 0)) > 0 else str(values['mode'])
    return SessionSettings(config_from_values(values, base), base, opts, mode,
                           float(values.get('tracked_shape_timeout', 0.5)), dict(values),
                           PlausibilityLimits.from_values(values),
                           float(values.get('solver_time_budget', SOLVER_TIME_BUDGET)))
