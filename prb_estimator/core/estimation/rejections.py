"""
Why an input produced no estimate: the reason codes and the rejection the session returns.

Every :class:`Reason` carries its code (the diagnostics' text key) and its diagnostic level.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

from prb_estimator.core.diagnostics import ERROR, WARN
from prb_estimator.core.estimation.estimate import Estimate


class Reason(enum.Enum):
    """Why an input produced no estimate: (code, diagnostic level)."""

    BAD_FIELD = ('bad_field', ERROR)                      # NaN/inf, wrong size, unknown frame
    BAD_GRADIENT = ('bad_gradient', WARN)
    BAD_CONSTRAINTS = ('bad_constraints', ERROR)          # also: unreachable fixture, wrong count
    BAD_TRACKED_SHAPE = ('bad_tracked_shape', WARN)
    # finite but beyond the plausibility limits (prb_estimator.core.estimation.plausibility)
    IMPLAUSIBLE_FIELD = ('implausible_field', ERROR)
    IMPLAUSIBLE_GRADIENT = ('implausible_gradient', WARN)          # the previous one is kept
    IMPLAUSIBLE_TRACKED_SHAPE = ('implausible_tracked_shape', WARN)
    STAMP_OUT_OF_WINDOW = ('stamp_out_of_window', ERROR)          # field or tracked shape
    CONSTRAINTS_DO_NOT_FIT = ('constraints_do_not_fit_model', ERROR)   # after a reconfiguration
    WAITING = ('waiting_for_input', WARN)                 # the mode lacks an input it needs
    STALE_TRACKED_SHAPE = ('stale_tracked_shape', WARN)
    NOT_CONVERGED = ('not_converged', ERROR)
    SOLVER_ERROR = ('solver_error', ERROR)
    SOLVER_BUDGET = ('solver_budget_exceeded', ERROR)   # given up after solver_time_budget
    # estimator_node: a field before its compiled kernels are warm (prb_estimator.core.compiled),
    # and every field after their warm-up failed
    KERNELS_WARMING = ('kernels_warming', WARN)
    KERNELS_FAILED = ('kernels_failed', ERROR)

    @property
    def code(self) -> str:
        return self.value[0]

    @property
    def level(self) -> int:
        return self.value[1]


# the reason of a bad input, by input name
BAD_INPUT = {'field': Reason.BAD_FIELD, 'field_gradient': Reason.BAD_GRADIENT,
             'constraints': Reason.BAD_CONSTRAINTS, 'tracker/shape': Reason.BAD_TRACKED_SHAPE}
# the reason of an implausible input, by input name
IMPLAUSIBLE_INPUT = {'field': Reason.IMPLAUSIBLE_FIELD,
                     'field_gradient': Reason.IMPLAUSIBLE_GRADIENT,
                     'tracker/shape': Reason.IMPLAUSIBLE_TRACKED_SHAPE}


@dataclass(frozen=True)
class Rejection:
    """
    An input that produced no estimate (or was not taken).

    Reason code, one-line text, which input, its stamp (ns), and the failed estimate if the solver
    ran (residual, iterations).
    """

    reason: Reason
    text: str
    input: str
    stamp_ns: int | None = None
    estimate: Estimate | None = None

    @property
    def code(self) -> str:
        return self.reason.code

    @property
    def level(self) -> int:
        return self.reason.level

    def __str__(self) -> str:
        return self.text
