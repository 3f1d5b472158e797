"""
Fitting PRB parameters to tip-load data (the paper's Sec. 3) and validating them.

The validation is against the reference rod. Plain numpy/scipy (matplotlib only for the
report), no rclpy.
"""
from .fit import FitResult, TipFitProblem, error_stats, fit, format_stats, solve_timing, tip_errors
from .models import General, Symmetric4, SymmetricN, make_model, uniform_params
from .output import fit_params_yaml, prb_object

__all__ = [
    'FitResult',
    'TipFitProblem',
    'error_stats',
    'fit',
    'format_stats',
    'solve_timing',
    'tip_errors',
    'General',
    'Symmetric4',
    'SymmetricN',
    'make_model',
    'uniform_params',
    'fit_params_yaml',
    'prb_object',
]
