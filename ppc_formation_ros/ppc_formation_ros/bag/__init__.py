"""rosbag2 MCAP bags, written and read without the rosbag2 C++ stack (format code only).

See shared/notes/rosbag2_mcap.md and docs/bags.md: a bag is a directory with `<name>_0.mcap`
and a version 9 `metadata.yaml`, readable by `ros2 bag info/play`, Foxglove, rosbags, mcap_ros2.
"""
