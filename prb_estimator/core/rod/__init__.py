"""
Geometrically exact reference rod (Kirchhoff/Cosserat statics) and reference data sets.

The rod gives the "verifiable data" of the paper's Sec. 3: data for fitting PRB parameters, the
validation of the PRB model, and the ground truth of the simulated lab. Plain numpy, no rclpy.
"""
from .cosserat import (DEFAULT_STEPS, PAPER_ROD, Fixture, PointLoad, Rod, RodSolution, TipMagnet,
                       solve)

__all__ = ['DEFAULT_STEPS', 'PAPER_ROD', 'Fixture', 'PointLoad', 'Rod', 'RodSolution', 'TipMagnet',
           'solve']
