"""The session format: ROS 2 messages (CDR, ros2msg schemas) in MCAP, realsense-ros topic names."""
