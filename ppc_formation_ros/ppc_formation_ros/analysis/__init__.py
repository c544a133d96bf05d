"""A run's outputs, from a Trajectory (offline, live or from a bag); never imports rclpy.

- run_output.py  DIR/summary.json, DIR/trajectory.npz and DIR/plots/
- plots.py       Trajectory -> PNG figures (matplotlib, Agg)
- animation.py   Trajectories -> an animated GIF or MP4
- check.py       the report behind scripts/check.py (rigidity, radii, Algorithm 1 per edge)
"""
