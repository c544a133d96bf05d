#!/usr/bin/env python3
"""Replay a rosbag2 MCAP bag (ours or any) with each topic's recorded QoS, paced by log_time.

Like `ros2 bag play BAG [--rate X] [--loop] [--topics T ...] [--clock HZ]`. Ctrl-C stops it.
A broken bag, or one with no messages on the topics to play, exits 2 with one line before
anything is published.
The code is the player node's (ppc_formation_ros/nodes/player.py, entry point `player`).
"""
from ppc_formation_ros.nodes.player import entry_point

if __name__ == "__main__":
    entry_point()
