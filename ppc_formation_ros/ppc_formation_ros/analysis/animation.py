"""Trajectories -> an animated GIF or MP4 (matplotlib's animation writers: PillowWriter for
.gif, FFMpegWriter for .mp4), one column per run, side by side.

Each column shows, in the x-y plane (a 3D run is projected on it):
- the agents' paths so far, the agents with their ids, and the target shape as a grey ghost
  aligned to the formation (core/alignment.py: a flipped formation visibly misses it); a
  unicycle run's paths and edges are its points xi, and each body is drawn with its heading;
- every edge coloured by its funnel margin, with the colours of /formation/markers
  (`convert.margin_rgba`: green at the funnel's centre, yellow, red at the bound, magenta outside);
- the time;
- below, the funnel of the run's worst edge (the smallest margin over the run): e(t) between
  its prescribed bounds, drawn up to the current time.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from ppc_formation_msgs_py.convert import margin_rgba  # noqa: E402

from ..core.alignment import align_target  # noqa: E402
from ..core.metrics import funnel_margins  # noqa: E402

WRITERS = {".gif": "pillow", ".mp4": "ffmpeg"}


def writer_for(path) -> animation.AbstractMovieWriter:
    """The writer for the file's suffix; ValueError names what is missing."""
    suffix = Path(path).suffix.lower()
    if suffix not in WRITERS:
        raise ValueError(f"{path}: the output must end in .gif or .mp4")
    if not animation.writers.is_available(WRITERS[suffix]):
        raise ValueError(f"{path}: writing {suffix} needs {WRITERS[suffix]}, which is not installed"
                         + (" (apt-get install ffmpeg), or write a .gif" if suffix == ".mp4" else ""))
    return animation.writers[WRITERS[suffix]]


def frame_indices(n_samples: int, frames: int) -> np.ndarray:
    """`frames` sample indices spread evenly from the first sample to the last."""
    return np.unique(np.round(np.linspace(0, n_samples - 1, max(1, min(frames, n_samples)))).astype(int))


def _title(traj) -> str:
    m = traj.meta
    return f"{m.get('controller', '?')}, disturbance x{m.get('disturbance_scale', 1):g}"


class _Column:
    """The artists of one run and how to update them to sample k."""

    def __init__(self, fig, gs, col, traj, title):
        self.traj = traj
        self.margins = funnel_margins(traj)
        q = traj.q[..., :2]
        self.ax = ax = fig.add_subplot(gs[0, col])
        lo, hi = q.reshape(-1, 2).min(axis=0), q.reshape(-1, 2).max(axis=0)
        pad = 0.1 * max(hi - lo) + 0.3
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(title or _title(traj), fontsize=9)
        ax.tick_params(labelsize=7)
        self.trails = [ax.plot([], [], lw=0.8, alpha=0.6)[0] for _ in range(q.shape[1])]
        self.ghost = LineCollection([], colors=[(0.35, 0.35, 0.35, 0.8)], linewidths=1.4, linestyles="--")
        ax.add_collection(self.ghost)
        self.edges = LineCollection([], linewidths=2.2)
        ax.add_collection(self.edges)
        self.dots = ax.scatter(q[0, :, 0], q[0, :, 1], s=30, c="tab:blue", zorder=3)
        self.labels = [ax.text(0, 0, str(a + 1), fontsize=7, ha="center", va="bottom") for a in range(q.shape[1])]
        self.bodies = traj.body_positions()[..., :2] if traj.heading is not None else None
        if self.bodies is not None:  # each body with its heading, behind its point
            self.arrows = ax.quiver(self.bodies[0, :, 0], self.bodies[0, :, 1], np.cos(traj.heading[0]),
                                    np.sin(traj.heading[0]), color="tab:orange", scale=25, width=0.006, zorder=4)
        self.clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, fontsize=8, va="top")
        # the worst edge's funnel
        self.worst = w = int(np.argmin(np.nan_to_num(self.margins, nan=-np.inf).min(axis=0)))
        i, j = traj.edges[w]
        self.fax = fax = fig.add_subplot(gs[1, col])
        fax.plot(traj.t, traj.e_upper[:, w], "r--", lw=0.8)
        fax.plot(traj.t, traj.e_lower[:, w], "r--", lw=0.8)
        fax.axhline(0.0, color="0.6", lw=0.5)
        finite = traj.e[:, w][np.isfinite(traj.e[:, w])]
        span = np.concatenate([finite, traj.e_upper[:, w], traj.e_lower[:, w]])
        fax.set_ylim(span.min() - 0.05 * np.ptp(span), span.max() + 0.05 * np.ptp(span))
        fax.set_xlim(traj.t[0], traj.t[-1])
        fax.set_xlabel("t [s]", fontsize=7)
        fax.set_ylabel(f"$e_{{{i}{j}}}$ [m]", fontsize=8)
        fax.set_title(f"worst edge ({i},{j}) in its funnel", fontsize=8)
        fax.tick_params(labelsize=7)
        self.err_line = fax.plot([], [], lw=1.2)[0]
        self.now_line = fax.axvline(traj.t[0], color="k", lw=0.6)

    def update(self, k: int) -> None:
        traj = self.traj
        q = traj.q[k, :, :2]
        for a, line in enumerate(self.trails):
            line.set_data(traj.q[: k + 1, a, 0], traj.q[: k + 1, a, 1])
        self.dots.set_offsets(q)
        if self.bodies is not None:
            self.arrows.set_offsets(self.bodies[k])
            self.arrows.set_UVC(np.cos(traj.heading[k]), np.sin(traj.heading[k]))
        for a, txt in enumerate(self.labels):
            txt.set_position((q[a, 0], q[a, 1] + 0.08))
        segs = [q[[i - 1, j - 1]] for i, j in traj.edges]
        self.edges.set_segments(segs)
        self.edges.set_color(margin_rgba(self.margins[k]))
        ghost = align_target(traj.q_star, traj.q[k])[:, :2]
        self.ghost.set_segments([ghost[[i - 1, j - 1]] for i, j in traj.edges])
        self.clock.set_text(f"t = {traj.t[k]:5.2f} s   min margin {np.nanmin(self.margins[k]):+.2f}")
        self.err_line.set_data(traj.t[: k + 1], traj.e[: k + 1, self.worst])
        self.now_line.set_xdata([traj.t[k], traj.t[k]])


def animate(trajs, out, frames: int = 100, fps: float = 10.0, dpi: int = 70, titles=None, progress=None) -> int:
    """Write the animation of one or more runs (drawn side by side, on the time samples of the
    first) to `out` (.gif or .mp4); returns the number of frames."""
    out = Path(out)
    writer_cls = writer_for(out)
    ncol = len(trajs)
    fig = plt.figure(figsize=(4.2 * ncol, 5.4))
    gs = fig.add_gridspec(2, ncol, height_ratios=[3.0, 1.2], hspace=0.35)
    cols = [_Column(fig, gs, c, tr, titles[c] if titles else None) for c, tr in enumerate(trajs)]
    fig.subplots_adjust(left=0.12, right=0.98, top=0.94, bottom=0.09, wspace=0.25)
    ks = frame_indices(len(trajs[0].t), frames)
    t0 = trajs[0].t

    def draw(n):
        for col in cols:  # the nearest sample of each run at the first run's time
            col.update(int(min(np.searchsorted(col.traj.t, t0[ks[n]]), len(col.traj.t) - 1)))
        if progress is not None and (n % 20 == 0 or n == len(ks) - 1):
            progress(f"[animate] frame {n + 1}/{len(ks)}")
        return []

    anim = animation.FuncAnimation(fig, draw, frames=len(ks), blit=False, repeat=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(out, writer=writer_cls(fps=fps), dpi=dpi)
    plt.close(fig)
    return len(ks)
