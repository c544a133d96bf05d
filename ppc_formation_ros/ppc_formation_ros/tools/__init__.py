"""Small ROS tools beside the system.

- pingpong.py         the benchmark's two-process round trip
- teleop_keyboard.py  the keyboard teleop of a real-time run's centroid (scripts/teleop.py)
"""
