#!/usr/bin/env python3
"""The ROS tables of docs/robots.md: PPC and the two conventional laws on the unicycle pentagon and
on MuJoCo's holonomic and differential-drive pentagons, at disturbance x1, x2, x4, through the ROS
system in lockstep (against the offline method), in real time, and on the lab interface."""
from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.cli.robots_ros_table import main

if __name__ == "__main__":
    cli.run_main(main)
