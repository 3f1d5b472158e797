"""ROS 2 nodes: thin glue around the pure modules."""
