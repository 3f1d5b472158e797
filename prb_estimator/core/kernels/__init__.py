"""
The numba-compiled estimate kernels (prb_estimator.core.compiled).

Imported only when the compiled kernels are active: nothing else imports numba. Each module
registers a warmer (compiled.register_warmer) that runs its kernels once on a small case.
"""
from prb_estimator.core.kernels import curve, equilibrium, fused, rod, shape  # noqa: F401
