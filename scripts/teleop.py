#!/usr/bin/env python3
"""Drive the formation's centroid from the keyboard, like teleop_twist_keyboard: geometry_msgs/Twist
on /formation/cmd_vel (world frame), taken as v_d by the leader of a real-time run.
Keys and options: --help (the code is ppc_formation_ros/tools/teleop_keyboard.py, entry point `teleop`)."""
from ppc_formation_ros.tools.teleop_keyboard import entry_point

if __name__ == "__main__":
    entry_point()
