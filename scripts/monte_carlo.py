#!/usr/bin/env python3
"""The Monte Carlo study of wrong-shape convergence, on Dask: seeded random initial conditions
for each formation, every law on the same draws, with and without the disturbance, each run
classified (right shape, wrong shape, not converged, collision, lost connectivity, inadmissible),
and where it started (its distances to Iso(F*) and Amb(F*), Ω_F, Ω_I). Rows are appended to
DIR/results.csv; a restart skips the rows already there. Amb(F*) is kept in DIR/ambiguity.json."""
import math
import sys
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core import study
from ppc_formation_ros.core.errors import ScenarioError
from ppc_formation_ros.core.scenario import METHODS
from ppc_formation_ros.core.robots import MODELS
from ppc_formation_ros.study.runner import Plan, load_config, robot_spec, run_study

DEFAULT_SCALES = ("0.1", "0.3", "0.6", "box")


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("configs", nargs="+", metavar="CONFIG",
                   help="scenario YAML, or generated:N:M:SEED (scripts/make_formation.py's scenario)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--draws", type=int, help="draws 0..N-1 per formation and scale")
    g.add_argument("--draw", type=int, help="only this draw index (to re-run rows); prints each row's class")
    p.add_argument("--seed", type=int, required=True, help="master seed (>= 0)")
    p.add_argument("--scales", nargs="+", default=list(DEFAULT_SCALES),
                   help="perturbation scales: s gives q* + s L N(0, I) (L: mean edge length); "
                        "'box' is uniform around q*; 'start+s' gives q0 + s L N(0, I) around the "
                        "scenario's own start (default: %(default)s)")
    p.add_argument("--laws", nargs="+", choices=study.STUDY_LAWS, default=list(study.STUDY_LAWS),
                   help="default: all three")
    p.add_argument("--disturbance-scales", nargs="+", type=float,
                   help="disturbance scales to run (default: 0 and each scenario's own scale)")
    p.add_argument("--method", choices=METHODS, default="sampled", help="default: %(default)s")
    p.add_argument("--rate", type=float, default=100.0,
                   help="control rate in Hz (sampled) / output rate (continuous) (default: %(default)s)")
    p.add_argument("--duration", type=float, default=10.0, help="horizon in s (default: %(default)s)")
    p.add_argument("--mu-factors", nargs="+", type=float, default=[1.0],
                   help="Algorithm 1's mu: the scenario's times each factor (default: %(default)s)")
    p.add_argument("--mu-bar-factors", nargs="+", type=float, default=[1.0],
                   help="the robustness constants mu_upper = mu_lower: the scenario's times each factor, "
                        "crossed with --mu-factors (default: %(default)s)")
    p.add_argument("--robot", choices=MODELS, help="run every formation on this robot model (default: each "
                   "scenario's; the rows' formation is then CONFIG+MODEL, docs/robots.md)")
    p.add_argument("--projection-distance", type=float, metavar="D",
                   help="with --robot unicycle: the projection distance d in m (default: 5 %% of the mean edge)")
    p.add_argument("--omega-f-only", action="store_true",
                   help="run only the draws that start in Omega_F and Omega_I (nearer q* than Amb(F*), admitted)")
    p.add_argument("--workers", type=int, default=2,
                   help="LocalCluster worker processes; 0 runs in this process without Dask (default: %(default)s)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler (instead of a LocalCluster)")
    p.add_argument("--out", required=True, help="output directory (DIR/results.csv)")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    args = p.parse_args(argv)

    if args.seed < 0:
        raise ScenarioError("--seed", f"must be >= 0, got {args.seed}")
    if args.draws is not None and args.draws < 1:
        raise ScenarioError("--draws", f"must be >= 1, got {args.draws}")
    if args.draw is not None and args.draw < 0:
        raise ScenarioError("--draw", f"must be >= 0, got {args.draw}")
    if args.workers < 0:
        raise ScenarioError("--workers", f"must be >= 0, got {args.workers}")
    for s in args.scales:
        try:
            study.parse_scale(s)
        except ValueError:
            raise ScenarioError("--scales", f"must be numbers >= 0, 'box' or 'start+' a number, got {s!r}") from None
    for name, factors in (("--mu-factors", args.mu_factors), ("--mu-bar-factors", args.mu_bar_factors)):
        if not all(math.isfinite(x) and x > 0 for x in factors):
            raise ScenarioError(name, f"must be finite and > 0, got {factors}")
    for ds in args.disturbance_scales or ():
        if not math.isfinite(ds) or ds < 0:
            raise ScenarioError("--disturbance-scales", f"must be finite and >= 0, got {ds}")
    if args.projection_distance is not None and args.robot != "unicycle":
        raise ScenarioError("--projection-distance", "needs --robot unicycle")
    configs = tuple(load_config(robot_spec(c, args.robot, args.projection_distance)) for c in dict.fromkeys(args.configs))
    plan = Plan(configs=configs, scales=tuple(dict.fromkeys(args.scales)),
                draws=tuple(range(args.draws)) if args.draws is not None else (args.draw,),
                laws=tuple(dict.fromkeys(args.laws)),
                disturbance_scales=(None if args.disturbance_scales is None
                                    else tuple(dict.fromkeys(args.disturbance_scales))),
                master_seed=args.seed, method=args.method, rate_hz=args.rate, duration=args.duration,
                mu_factors=tuple(dict.fromkeys(args.mu_factors)), mu_bar_factors=tuple(dict.fromkeys(args.mu_bar_factors)),
                omega_f_only=args.omega_f_only)
    for c in configs:  # validates the method, rate, horizon and robustness constants against each scenario
        sc = c.scenario.with_overrides(method=args.method, rate_hz=args.rate, duration=args.duration)
        for mus in plan.robustness(sc):
            study.with_robustness(sc, *mus)

    def show(row, existing):
        print(f"{row['name']} scale {row['scale']} draw {row['draw']} {row['law']} disturbance x{float(row['disturbance_scale']):g} "
              f"mu {float(row['mu']):g} mu_bar {float(row['mu_upper']):g}: {row['outcome']}, in Omega_F {row['in_omega_f']} "
              f"(formation digest {row['digest']})" + (" (already in results.csv)" if existing else ""))

    s = run_study(plan, Path(args.out), workers=args.workers, scheduler=args.scheduler,
                  progress=not args.no_progress, on_row=show if args.draw is not None else None)
    print(f"{s['rows_run']} rows run, {s['rows_skipped']} already in {args.out}/results.csv, "
          f"wall {s['wall_time_s']:.1f} s", file=sys.stderr)
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
