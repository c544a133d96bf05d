"""Trajectory -> the paper's figures as PNG files (matplotlib, Agg backend; no display needed)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_all(traj, out_dir) -> list[Path]:
    """Write every figure that applies to this run; return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [edge_errors(traj, out / "edge_errors.png"), trajectories(traj, out / "trajectories.png"),
             error_norm(traj, out / "error_norm.png")]
    if traj.centroid_velocity is not None:
        paths.append(centroid_velocity(traj, out / "centroid_velocity.png"))
    if traj.heading is not None:
        paths.append(headings(traj, out / "headings.png"))
    return paths


def _title(traj) -> str:
    m = traj.meta
    rate = f" @ {m['rate_hz']:g} Hz" if m.get("rate_hz") else ""
    robot = f", unicycles (d = {m['projection_distance']:.3g} m)" if traj.heading is not None else ""
    plant = f", {m['plant']}" if m.get("plant", "kinematic") != "kinematic" else ""
    return (f"{m['scenario']}: {m['controller']} ({m['method']}{rate}), disturbance "
            f"x{m['disturbance_scale']:g}{robot}{plant}")


def edge_errors(traj, path) -> Path:
    """Each edge's e_ij(t) with the prescribed performance bounds dashed (paper Figs. 4, 6-8)."""
    l = traj.e.shape[1]
    cols = 2 if l > 3 else 1
    rows = int(np.ceil(l / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 2.1 * rows), sharex=True, squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= l:
            ax.set_visible(False)
            continue
        i, j = traj.edges[k]
        ax.plot(traj.t, traj.e[:, k], lw=1.2, label=f"$e_{{{i}{j}}}$")
        ax.plot(traj.t, traj.e_upper[:, k], "r--", lw=0.9)
        ax.plot(traj.t, traj.e_lower[:, k], "r--", lw=0.9)
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.set_ylabel(f"$e_{{{i}{j}}}$ [m]" + (r" ($\xi$)" if traj.heading is not None else ""))
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(_title(traj), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def trajectories(traj, path) -> Path:
    """Agent paths with the initial and final frameworks (3D for m = 3; paper Figs. 3, 5, 9)."""
    q = traj.q
    m = q.shape[2]
    fig = plt.figure(figsize=(6, 5.5))
    ax = fig.add_subplot(111, projection="3d" if m == 3 else None)
    for a in range(q.shape[1]):
        ax.plot(*[q[:, a, c] for c in range(m)], lw=1.0, label=f"agent {a + 1}")
        ax.scatter(*[q[0, a, c] for c in range(m)], marker="o", s=18)
        ax.scatter(*[q[-1, a, c] for c in range(m)], marker="s", s=22)
    for snap, style in ((q[0], ":"), (q[-1], "-")):
        for i, j in traj.edges:
            seg = snap[[i - 1, j - 1]]
            ax.plot(*[seg[:, c] for c in range(m)], "k" + style, lw=0.8)
    if traj.centroid_velocity is not None:
        c = q.mean(axis=1)
        ax.plot(*[c[:, k] for k in range(m)], "k*", ms=2, alpha=0.4, label="centroid")
    if traj.heading is not None:  # the bodies, d behind the points the law moves
        p = traj.body_positions()
        for a in range(p.shape[1]):
            ax.plot(p[:, a, 0], p[:, a, 1], color="0.5", lw=0.6, ls="--")
        ax.plot([], [], color="0.5", lw=0.6, ls="--", label="bodies")
    if m == 2:
        ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, loc="best")
    return _save(fig, ax, traj, path)


def _save(fig, ax, traj, path) -> Path:
    """Title the axes with the run, and write and close the figure."""
    ax.set_title(_title(traj), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def error_norm(traj, path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.semilogy(traj.t, np.maximum(np.linalg.norm(traj.e, axis=1), 1e-16))
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|e\|$ [m]")
    ax.grid(alpha=0.3, which="both")
    return _save(fig, ax, traj, path)


def centroid_velocity(traj, path) -> Path:
    """The centroid velocity against v_d (paper §6.3)."""
    m = traj.v_d.shape[1]
    fig, axes = plt.subplots(m, 1, figsize=(6, 1.8 * m + 0.6), sharex=True)
    for c, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(traj.cv_t, traj.centroid_velocity[:, c], lw=1.4, label="centroid velocity")
        ax.plot(traj.cv_t, traj.v_d[:, c], "r--", lw=1.0, label="$v_d$")
        ax.set_ylabel("xyz"[c] + " [m/s]")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.suptitle(_title(traj), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def headings(traj, path) -> Path:
    """Each unicycle's heading theta_i(t), unwrapped."""
    fig, ax = plt.subplots(figsize=(6, 3))
    for a in range(traj.heading.shape[1]):
        ax.plot(traj.t, np.unwrap(traj.heading[:, a]), lw=1.0, label=f"agent {a + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\theta_i$ [rad]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return _save(fig, ax, traj, path)
