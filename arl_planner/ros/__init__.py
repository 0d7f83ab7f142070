"""ROS 2: message conversions, the wire formats, the nodes."""
