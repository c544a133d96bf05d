#!/usr/bin/env python3
"""The delay sweep of docs/delay_sweep.md: the aware law `ppc` on the pentagon under a channel
delay, with and without a declared delay bound, offline `sampled` method (the lockstep
semantics: loss costs no steps there): final shape error, min funnel margin, exit events, and
what `scripts/check.py --rate HZ --delay-ms D` predicted before the run.
"""
import warnings
from pathlib import Path

import numpy as np

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core.channel import Channel
from ppc_formation_ros.core.feasibility import analyze
from ppc_formation_ros.core.metrics import summarize
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
#: (scenario, disturbance scale, rate): pentagon_realtime is the 100 Hz demo scenario
SETS = (("pentagon_realtime", 0.5, 100.0), ("pentagon_realtime", 0.25, 200.0), ("pentagon_realtime", 0.5, 500.0),
        ("pentagon", 1.0, 1000.0))
HOPS = (0, 1, 2, 5)  # one-way delay in control periods

HEADER = ("scenario", "disturbance", "rate [Hz]", "delay each way [ms]", "d [steps]", "declared bound [ms]",
          "predicted", "final shape error", "min funnel margin", "exit events")
INTRO = ("Produced by `scripts/delay_sweep.py` (the aware law `ppc`, offline `sampled` method "
         "with the channel model of docs/conventions.md \"Channel delay\", the scenario's full duration). The "
         "delay is modelled, as in lockstep, where loss costs no steps. *d* is the total loop delay "
         "(measurement + command). *predicted* is `scripts/check.py CONFIG --rate HZ --delay-ms D "
         "--delay-bound-ms B` before the run: `feasible`, `marginal`, `unstable` (the law's fastest mode is "
         "beyond 2 sin(pi/(2(2d+1)))) or `infeasible` (the funnel is narrower than the drift over 1 + d "
         "periods; `loop unstable` when the law's loop is too). A margin > 0 means every error stayed "
         "strictly inside its bounds; `diverged`: the run grew without bound (its commands stayed finite).")


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("--out", default=str(ROOT / "docs" / "delay_sweep.md"))
    args = p.parse_args(argv)
    rows = []
    for name, scale, rate in SETS:
        base = load_scenario(ROOT / "config" / f"{name}.yaml").with_overrides(
            method="sampled", disturbance_scale=scale, rate_hz=rate)
        for hops in HOPS:
            for bound_steps in sorted({0, 2 * hops}):
                sc = base.with_overrides(channel=Channel(delay_s=hops / rate, seed=1), delay_bound_s=bound_steps / rate)
                rep = analyze(sc)
                with warnings.catch_warnings(), np.errstate(all="ignore"):
                    warnings.simplefilter("ignore")  # a diverging run overflows
                    s = summarize(simulate(sc))
                predicted = rep.verdict + (", loop unstable" if rep.verdict == "infeasible" and not rep.stable else "")
                shape = s["final_shape_error"]
                shape = f"{shape:.4f}" if shape < 10 else "diverged"
                margin = s["min_funnel_margin"]
                margin = f"{margin:+.3g}" if margin > -1e3 else "diverged"
                rows.append(f"| {name} | x{scale:g} | {rate:g} | {hops / rate * 1e3:g} | {rep.delay.steps} "
                            f"| {bound_steps / rate * 1e3:g} | {predicted} | {shape} | {margin} | {s['funnel_exit_events']} |")
                print(rows[-1], flush=True)
    cli.write_sweep(args.out, "Delay sweep", INTRO, HEADER, rows)
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
