#!/usr/bin/env python3
"""Run the decentralized ROS 2 system (see ppc_formation_ros/cli/run_formation.py, or --help)."""
from ppc_formation_ros.cli.run_formation import entry_point

if __name__ == "__main__":
    entry_point()
