#!/usr/bin/env python3
"""Check a scenario: rigidity (with margin), radii, Algorithm 1 bounds per edge, admissibility."""
import argparse

from ppc_formation_ros import cli
from ppc_formation_ros.check import check_lines
from ppc_formation_ros.core.scenario import load_scenario


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("config", help="scenario YAML")
    args = p.parse_args(argv)
    sc = load_scenario(args.config)  # raises ScenarioError (exit 2) for any infeasibility
    print("\n".join(check_lines(sc)))
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
