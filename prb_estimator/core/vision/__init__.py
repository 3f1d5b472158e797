"""
Stereo shape tracking of the manipulator (pure OpenCV + numpy, no rclpy).

Modules: :mod:`camera` (pinhole model, epipolar geometry), :mod:`segmentation` (colour /
background masks), :mod:`centerline` (sub-pixel 2D centrelines), :mod:`stereo` (matching,
triangulation, spline), :mod:`renderer` (synthetic camera images of a tube), :mod:`tracker`
(the pipeline) and :mod:`sync` (approximate-time pairing of two image streams).
"""
