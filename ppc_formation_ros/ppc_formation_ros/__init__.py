"""ppc_formation_ros: the paper's formation controller, offline and on ROS 2 Jazzy.

Subpackages, from the bottom layer up (imports run downwards only; tests/test_layout.py):
- core/      the mathematics: pure NumPy/SciPy, never rclpy, messages or plotting
- runtime/   process-level settings shared by nodes and launcher (real-time scheduling)
- analysis/  a run's outputs: summary and trajectory files, figures, animations, check reports
- bag/       rosbag2 MCAP bags: writing, reading, validating, and a bag back to a run
- nodes/     the rclpy nodes: thin adapters from messages to the core and back
- launcher/  the orchestration of a run's processes (never imports rclpy)
- study/     the Monte Carlo study on Dask and its report
- tools/     small ROS tools: the benchmark's ping-pong, the keyboard teleop
- cli/       the command-line front ends' shared pieces and the run_formation command
"""
