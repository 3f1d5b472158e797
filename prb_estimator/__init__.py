"""prb_estimator: pseudo-rigid-body shape and contact-force estimation for magnetic continuum
manipulators (core logic in plain numpy; ROS 2 glue in prb_estimator.ros.nodes)."""

__version__ = '0.1.0'
