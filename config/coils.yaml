# Default coil system: six electromagnets around a spherical workspace, resembling BigMag
# (the paper's lab: six coils around a workspace about 10 cm across). Read by
# prb_estimator.core.coils.model.load_coil_config; frame `world`, SI units.
#
# Choices (a model, not BigMag's calibration):
# - Coils on a sphere of radius 0.175 m around the workspace centre, in two rings of three:
#   upper ring at +25 deg elevation (azimuth 0, 120, 240 deg), lower ring at -25 deg (azimuth
#   60, 180, 300 deg); every axis points at the centre (positive current = dipole towards the
#   centre). Not the octahedron (+-35.26 deg): there the six gradient patterns at the centre span
#   only two dimensions and field + force (6x6) is singular. Here the scaled 6x6 field+force
#   system has condition ~12 at the centre (median over dipole directions; median 20, p90 ~120
#   over the workspace and dipole directions).
# - Effective dipole strength 25 A m^2 per ampere per coil (an iron-cored coil; a 1000-turn air
#   coil of 9 cm radius has the same N pi a^2), max 20 A. Point-dipole model at 20 A (measured
#   by bench/bench_coils.py): |B| of 34.6 mT reachable in every direction at the centre (20.5 mT
#   at the worst point of the 5 cm-radius workspace); one coil's gradient 0.39 T/m at the centre,
#   up to 1.5 T/m at the workspace edge next to it; all six together up to 0.45 T/m in dBz/dz
#   at the centre (|G| up to 1.5 T/m). A force on |mu| = 0.176 A m^2 with zero field, in every
#   direction, is ~13 mN for a typical dipole direction at the centre (much less for a few
#   near-singular ones: six coils for six constraints).
# - exclusion_radius: points closer than this to a coil centre are inside the coil body, where
#   the model is not valid (the dipole approximation of a loop of radius a needs r >= 12.5 a for
#   1 % field accuracy, 16 a for the gradient: for a real
#   rig use a measured field map, prb_estimator.core.coils.model.FieldMapCoilModel).
name: bigmag_like_6
workspace_center: [0.0, 0.0, 0.0]
workspace_radius: 0.05
defaults:
  moment_per_ampere: 25.0   # A m^2 / A
  max_current: 20.0         # A
  exclusion_radius: 0.06    # m
coils:
  - {name: coil_1, position: [0.158604, 0.0, 0.073958], axis: [-0.906308, 0.0, -0.422618]}
  - {name: coil_2, position: [-0.079302, 0.137355, 0.073958], axis: [0.453154, -0.784886, -0.422618]}
  - {name: coil_3, position: [-0.079302, -0.137355, 0.073958], axis: [0.453154, 0.784886, -0.422618]}
  - {name: coil_4, position: [0.079302, 0.137355, -0.073958], axis: [-0.453154, -0.784886, 0.422618]}
  - {name: coil_5, position: [-0.158604, 0.0, -0.073958], axis: [0.906308, 0.0, 0.422618]}
  - {name: coil_6, position: [0.079302, -0.137355, -0.073958], axis: [-0.453154, 0.784886, 0.422618]}
