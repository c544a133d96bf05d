#!/usr/bin/env python3
"""The rate sweep of docs/rate_sweep.md: for the bundled scenarios, the exact (ppc_exact) and
the sampled-data-aware (ppc) laws from 10 Hz to 2 kHz, offline `sampled` method: final shape
error, min funnel margin, and what the feasibility analysis predicted before the run.
"""
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core.feasibility import analyze
from ppc_formation_ros.core.metrics import summarize
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
RATES = (10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0)
SETS = (("pentagon", 1.0), ("pentagon", 2.0), ("pentagon", 4.0), ("tetrahedron", 1.0), ("maneuver", 1.0))

HEADER = ("scenario", "disturbance", "rate [Hz]", "law", "predicted", "final shape error", "min funnel margin",
          "exit events")
INTRO = ("Produced by `scripts/rate_sweep.py` (offline `sampled` method, the scenario's full "
         "duration). *predicted* is `scripts/check.py CONFIG --rate HZ` before the run: `feasible`, `marginal` "
         "(width/drift < 1.5 on some edge), `unstable` (the exact law's loop goes unstable) or `infeasible` (the "
         "funnel becomes narrower than what the disturbance moves an edge in one period). A margin > 0 means every "
         "error stayed strictly inside its bounds.")


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("--out", default=str(ROOT / "docs" / "rate_sweep.md"))
    args = p.parse_args(argv)
    rows = []
    for name, scale in SETS:
        base = load_scenario(ROOT / "config" / f"{name}.yaml").with_overrides(method="sampled", disturbance_scale=scale)
        for rate in RATES:
            for law in ("ppc_exact", "ppc"):
                sc = base.with_overrides(rate_hz=rate, law=law)
                rep = analyze(sc)
                why = []
                if not rep.stable:
                    why.append(f"loop unstable from {rep.unstable_from:.2g} s")
                if not rep.funnel_feasible:
                    t = min(e.infeasible_from for e in rep.edges if e.infeasible_from is not None)
                    why.append(f"funnel too narrow from {t:.2g} s")
                s = summarize(simulate(sc))
                rows.append(f"| {name} | x{scale:g} | {rate:g} | {law} | {rep.verdict}{' (' + '; '.join(why) + ')' if why else ''} "
                            f"| {s['final_shape_error']:.4f} | {s['min_funnel_margin']:+.3g} | {s['funnel_exit_events']} |")
                print(rows[-1], flush=True)
    cli.write_sweep(args.out, "Rate sweep", INTRO, HEADER, rows)
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
