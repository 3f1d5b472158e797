"""
Rosbag2 recording, offline replay and evaluation reports without a ROS install (rosbags).

- :mod:`prb_estimator.core.bagfile.topics`: the docs/interfaces.md topics and their types
  (DEFAULT_TOPICS).
- :mod:`prb_estimator.ros.bag.record`: ``BagRecorder(node, out_path, topics=None, namespace='')``.
- :mod:`prb_estimator.ros.bag.writer`: ``BagWriter``, rosbag2 bags as Jazzy's `ros2 bag record`
  writes them.
- :mod:`prb_estimator.ros.bag.reader`: ``BagReader(path)`` → (topic, rclpy message, log_time_ns).
- :mod:`prb_estimator.ros.bag.replay`: ``replay(in_bag, out_bag, values) -> ReplayStats``.
- :mod:`prb_estimator.ros.bag.report`: ``report(bag_path, out_dir) -> Report``.
- :mod:`prb_estimator.ros.bag.uncertainty`: ``force_coverage(bag_path, namespace) -> Coverage``.
- :mod:`prb_estimator.ros.bag.calibration_frames`: a calibration run's fused-problem frames.
- :mod:`prb_estimator.ros.bag.extract`: ``BagTopics``, a bag's topics as time series in prb_base.
- :mod:`prb_estimator.ros.bag.calibrate`: ``calibrate_bag``, a calibration bag into a params file.

The statistics over those series are :mod:`prb_estimator.core.evaluation`.

The submodules are imported on first use (``from prb_estimator.ros.bag import replay`` works).
"""
from prb_estimator.core.bagfile.errors import BagError, TruncatedBagError

__all__ = ['BagError', 'TruncatedBagError']
