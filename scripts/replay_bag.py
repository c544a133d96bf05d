#!/usr/bin/env python3
"""Replay a rosbag2 MCAP bag (ours or any) with each topic's recorded QoS, paced by log_time.

Like `ros2 bag play BAG [--rate X] [--loop] [--topics T ...] [--clock HZ]`. Ctrl-C stops it.
The code is the player node's (ppc_formation_ros/nodes/player.py, entry point `player`).
"""
from ppc_formation_ros.nodes.player import entry_point

if __name__ == "__main__":
    entry_point()
