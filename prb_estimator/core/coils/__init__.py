"""
Electromagnetic coil system.

Actuation models (field and gradient linear in the currents) and the inverse (currents for a
wanted field and force on the tip dipole). Pure numpy.
"""
from prb_estimator.core.coils.inverse import (CurrentSolution, CurrentSolver, InvalidCommand,
                                              StackedInverse)
from prb_estimator.core.coils.model import (MU0, CoilModel, CoilSystemConfig, DipoleCoilModel,
                                            FieldMapCoilModel, OutsideModelError,
                                            default_coils_path, dipole_wrench, force_matrix,
                                            gradient_rows, load_coil_config, sample_field_map)

__all__ = ['MU0', 'CoilModel', 'CoilSystemConfig', 'CurrentSolution', 'CurrentSolver',
           'DipoleCoilModel',
           'FieldMapCoilModel', 'InvalidCommand', 'OutsideModelError', 'StackedInverse',
           'default_coils_path',
           'dipole_wrench', 'force_matrix', 'gradient_rows', 'load_coil_config',
           'sample_field_map']
