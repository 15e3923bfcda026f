"""ROS 2 nodes: thin shells that translate messages, call the core, and publish."""
