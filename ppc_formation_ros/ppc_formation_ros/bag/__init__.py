"""rosbag2 MCAP bags, written and read without the rosbag2 C++ stack (format code only).

A bag is a directory with `<name>_0.mcap` and a version 9 `metadata.yaml`, readable by
`ros2 bag info/play`, Foxglove, rosbags and mcap_ros2 (docs/bags.md).

- writer.py    writing a bag; schema.py: ros2msg schemas; qos_yaml.py: QoS as rosbag2 writes it
- reader.py    reading any bag in log-time order, and recovering a truncated one
- validate.py  the one check every bag tool makes first
- info.py      what is in a bag, as `ros2 bag info` tells it
- run.py       one of our bags -> (Scenario, Trajectory)
"""
