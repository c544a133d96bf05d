"""The leader's desired velocity under teleop: a slew-rate (acceleration) limit.

A teleop command, or the switch back to the scenario's v_d when commands go stale, can change
v_d in one step. The leader adds n v_d to one agent, so such a step jolts every edge at it; in
a real-time run, whose commands arrive up to a period late on a loaded machine, that once drove
a 100 Hz pentagon out of its funnel and unstable. Limiting |dv_d/dt| keeps the reference smooth.
"""
from __future__ import annotations

import numpy as np


def slew_limit(previous: np.ndarray, target: np.ndarray, max_change: float) -> np.ndarray:
    """`target`, moved no further than `max_change` (Euclidean) from `previous`."""
    previous = np.asarray(previous, dtype=float)
    step = np.asarray(target, dtype=float) - previous
    norm = float(np.linalg.norm(step))
    if norm <= max_change:
        return previous + step
    return previous + step * (max_change / norm)
