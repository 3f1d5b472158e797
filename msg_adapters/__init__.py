"""The one place that converts between ROS 2 messages and numpy / plain Python values."""
