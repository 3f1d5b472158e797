"""
The catheter of the paper's Sec. 4.1/4.3, in SI units.

The one place for its constants (the node schemas' defaults, the simulated lab, the demo and the
closed loop read them from here).
An 82 mm PEBAX tube, OD 2 mm, ID 1.2 mm (I = π/64 (OD⁴ − ID⁴) = 6.836e-13 m⁴), E = 300 MPa (a
typical PEBAX 63D value; the paper does not give E), held at 30 and 60 mm by two fixtures, with
four 0.38 g ring magnets at the tip, |μ| = 0.176 A·m².
"""
from __future__ import annotations

LENGTH = 0.082                       # m
YOUNGS_MODULUS = 300e6               # Pa
SECOND_MOMENT = 6.836e-13            # m^4
POISSON = 0.4                        # (torsion stiffness of the reference rod)
CONTACT_ARC_LENGTHS = (0.030, 0.060)  # m from the base, one per fixture
DIPOLE_MOMENT = 0.176                # A m^2
MAGNET_MASS = 1.52e-3                # kg (4 x 0.38 g)
MAGNET_LENGTH = 0.008                # m (4 rings x 2 mm, a rigid body over the end of the tube)
# kg/m (PEBAX 1010 kg/m^3, OD 2 mm, ID 1.2 mm: a lab weighs its tube)
TUBE_LINEAR_DENSITY = 2.03e-3
TUBE_RADIUS = 0.001                  # m (OD 2 mm)
GRAVITY = (0.0, 0.0, -9.81)          # m/s^2, world
