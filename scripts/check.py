#!/usr/bin/env python3
"""Check a scenario: rigidity (with margin), radii, Algorithm 1 bounds per edge, admissibility;
with --rate, the sampled-data feasibility (loop stability and funnel width vs disturbance)."""
import argparse

from ppc_formation_ros import cli
from ppc_formation_ros.check import check_lines
from ppc_formation_ros.core.errors import ScenarioError
from ppc_formation_ros.core.feasibility import analyze
from ppc_formation_ros.core.laws import LAWS
from ppc_formation_ros.core.scenario import load_scenario


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("config", help="scenario YAML")
    p.add_argument("--rate", type=float, help="also analyze sampled-data feasibility at this control rate (Hz)")
    p.add_argument("--controller", choices=LAWS, help="law for the feasibility analysis (default: the scenario's)")
    p.add_argument("--disturbance-scale", type=float, help="multiply the scenario's disturbance")
    p.add_argument("--disturbance-bound", type=float,
                   help="declared bound on every agent's ||delta_i|| in m/s (real robots), instead of the model")
    args = p.parse_args(argv)
    sc = load_scenario(args.config).with_overrides(  # raises ScenarioError (exit 2) for any infeasibility
        law=args.controller, disturbance_scale=args.disturbance_scale, rate_hz=args.rate)
    print("\n".join(check_lines(sc)))
    if args.rate is not None:
        if args.disturbance_bound is not None and args.disturbance_bound < 0:
            raise ScenarioError("--disturbance-bound", "must be >= 0")
        print("\n".join(analyze(sc, args.rate, declared_bound=args.disturbance_bound).lines()))
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
