"""The command-line front ends (scripts/ and the console scripts).

- common.py         argparse types, scenario options, exit codes and the one-line error path
- run_formation.py  the run_formation command (scripts/run_formation.py)
- robots_table.py   the measured tables of docs/robots.md (scripts/robots_table.py)
- robots_ros_table.py  its ROS tables: lockstep, real time, the lab interface (scripts/robots_ros_table.py)
"""
