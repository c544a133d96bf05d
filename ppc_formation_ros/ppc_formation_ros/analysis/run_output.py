"""Writing a run's outputs: DIR/summary.json, DIR/trajectory.npz and DIR/plots/*.png.

Offline, live and bag runs all end here, so their outputs have one layout.
"""
from __future__ import annotations

from pathlib import Path

from ..core.metrics import summarize, write_summary


def write_run(traj, out_dir, extra: dict | None = None, plots: bool = True) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(traj, extra)
    write_summary(summary, out / "summary.json")
    traj.save_npz(out / "trajectory.npz")
    if plots:
        from .plots import plot_all  # matplotlib only when figures are wanted

        plot_all(traj, out / "plots")
    return summary
