"""Process-level settings shared by the nodes and the launcher; never imports rclpy.

- scheduling.py  SCHED_FIFO for the control loop's processes (docs/conventions.md "Scheduling")
"""
