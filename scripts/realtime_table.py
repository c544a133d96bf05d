#!/usr/bin/env python3
"""Regenerate docs/realtime.md: the real-time pentagon (config/pentagon_realtime.yaml, frame seed
3, 8 s) at rising rates, unrecorded and recorded, with the agents following their own measured
delay and without (--no-delay-adaptation), each forced past its warm-up, against what the warm-up
said. Every row is one run (docs/reliability.md "Overloaded loops")."""
import tempfile
import time
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.launcher import run_formation

ROOT = Path(__file__).resolve().parent.parent
RATES = (250.0, 500.0, 1000.0)


def row(sc, rate: float, record: bool, adapt: bool, tmp: Path) -> str:
    run = sc.with_overrides(method="sampled", rate_hz=rate)
    out = tmp / f"{rate:g}_{record}_{adapt}"
    res = run_formation(run, "realtime", out, plots=False, record=record, force=True, adapt_delay=adapt,
                        report=lambda m: None)
    s = res.summary or {}
    warm = s.get("warmup", "")
    verdict = "sustained" if warm.endswith("sustained") else ("refused" if "not sustainable" in warm else "?")
    lat = (f"{s['latency_p50_ms']:.3g} / {s['latency_p99_ms']:.3g}" if s.get("latency_p50_ms") is not None
           else "n/a")
    unanswered = s.get("unanswered_steps") or [0]
    late = s.get("late_commands") or [0]
    lost = s.get("loop_lost_at")
    return (f"| {rate:g} Hz | {'yes' if record else 'no'} | {'yes' if adapt else 'no'} | {verdict} | {lat} | "
            f"{min(unanswered)}–{max(unanswered)} of {s.get('steps', 0)} | {min(late)}–{max(late)} | {s.get('min_funnel_margin', float('nan')):+.3g} | "
            f"{s.get('final_shape_error', float('nan')):.3g} | {res.exit_code}"
            f"{f' at {lost:.3g} s' if lost is not None else ''} |")


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("--out", default=str(ROOT / "docs" / "realtime.md"), help="the page (default: %(default)s)")
    p.add_argument("--duration", type=cli.positive, default=8.0, help="simulated seconds of each run")
    args = p.parse_args(argv)
    sc = load_scenario(ROOT / "config" / "pentagon_realtime.yaml").with_overrides(frame_seed=3, duration=args.duration)
    rows, t0 = [], time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for rate in RATES:
            for record in (False, True):
                for adapt in (True, False):
                    rows.append(row(sc, rate, record, adapt, Path(tmp)))
                    print(rows[-1], flush=True)
    cli.write_sweep(args.out, "Real time at rising rates: held, or stopped, never diverged",
                    f"Produced by `scripts/realtime_table.py` ({len(rows)} runs, {time.monotonic() - t0:.0f} s, on this "
                    f"machine's 2 cores; {time.strftime('%Y-%m-%d')}). The pentagon of `config/pentagon_realtime.yaml`, "
                    f"frame seed 3, {args.duration:g} s, each run forced past its warm-up (`--force`); *adapts*: the "
                    "agents run the gain cap of their own measured delay (`--no-delay-adaptation` turns it off); "
                    "*warm-up*: what the check before the first step said of the rate; *unanswered*: steps no "
                    "command answered, the fewest and the most of one agent; *late*: commands that came more than a "
                    "period after their measurement, likewise; *exit* 3: the world stopped the robots "
                    "(an overrun, or the formation left the law's domain), at the time given "
                    "(docs/reliability.md \"Overloaded loops\").",
                    ["rate", "recorded", "adapts", "warm-up", "latency p50 / p99 ms", "unanswered", "late",
                     "min funnel margin", "final shape error", "exit"], rows)
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
