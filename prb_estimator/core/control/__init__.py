"""
Closed-loop tip control on the PRB model (pure numpy; the ROS glue is tip_controller_node).

- :mod:`prb_estimator.core.control.tip`: ∂tip/∂B, ∂tip/∂G, ∂tip/∂F by the implicit function
  theorem, equilibrium stability, inverse statics with a field-magnitude limit (with or without
  fixtures).
- :mod:`prb_estimator.core.control.loop`: the controller (feed-forward + predictor/integral
  feedback, limits, hold on a stale measurement; see docs/control.md).
- :mod:`prb_estimator.core.control.registration`: a tracker's offset from the clamp (its camera
  calibration error), fitted near the clamp and subtracted from measured tips.
"""
from prb_estimator.core.control.loop import (Command, ControllerSettings, ControllerState,
                                             TipController)
from prb_estimator.core.control.tip import (InverseResult, TipJacobian, TipStatics, damped_pinv,
                                            inverse_statics, tip_field_jacobian)

__all__ = ['Command', 'ControllerSettings', 'ControllerState', 'TipController', 'InverseResult',
           'TipJacobian', 'TipStatics', 'damped_pinv', 'inverse_statics', 'tip_field_jacobian']
