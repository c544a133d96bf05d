#!/usr/bin/env python3
"""The measured tables of docs/robots.md: PPC and the two conventional laws on the unicycle
pentagon and on MuJoCo's holonomic and differential-drive pentagons, at disturbance x1, x2, x4."""
from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.cli.robots_table import main

if __name__ == "__main__":
    cli.run_main(main)
