#!/usr/bin/env python3
"""Run the decentralized ROS 2 system (see ppc_formation_ros/launcher/cli.py, or --help)."""
from ppc_formation_ros.launcher.cli import entry_point

if __name__ == "__main__":
    entry_point()
