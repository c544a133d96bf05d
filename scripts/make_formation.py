#!/usr/bin/env python3
"""Generate a random scenario: a minimally and infinitesimally rigid formation grown by Henneberg
moves (vertex additions and edge splits), a perturbed start that Algorithm 1 admits, and
sum-of-sinusoid disturbances on some agents. The same arguments give a byte-identical file."""
import sys
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.core.errors import ScenarioError
from ppc_formation_ros.core.generate import GeneratorOptions, generate
from ppc_formation_ros.core.laws import LAWS
from ppc_formation_ros.core.scenario import METHODS

D = GeneratorOptions()


def canonical_command(p, args) -> str:
    """The command that makes this file, without --out and with the options that differ from
    their defaults: the file's first line, the same wherever it is written."""
    words = ["scripts/make_formation.py"]
    for action in p._actions:
        value = getattr(args, action.dest, None)
        if not action.option_strings or action.dest in ("help", "out") or value is None or value == action.default:
            continue
        value = " ".join(map(str, value)) if isinstance(value, (list, tuple)) else value
        words += [action.option_strings[0], str(value)]
    return " ".join(words)


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__)
    p.add_argument("--agents", type=int, required=True, help="n, at least m+1")
    p.add_argument("--dimension", type=int, choices=(2, 3), required=True, help="m")
    p.add_argument("--seed", type=int, required=True, help="non-negative integer")
    p.add_argument("--out", help="output YAML (default: stdout)")
    p.add_argument("--name", help="scenario name (default: generated_<m>d_<n>_s<seed>)")
    p.add_argument("--perturbation", type=float, default=D.perturbation,
                   help="radius of each agent's initial displacement from q* in m (default: %(default)s)")
    p.add_argument("--edge-length", type=float, nargs=2, metavar=("MIN", "MAX"), default=(D.edge_min, D.edge_max),
                   help="range of the target edge lengths; MIN is also the least distance of any pair (default: %(default)s)")
    p.add_argument("--split-share", type=float, default=D.split_share,
                   help="probability that a Henneberg move is an edge split (default: %(default)s)")
    p.add_argument("--safety-radius", type=float, default=D.safety_radius, help="r_si (default: %(default)s)")
    p.add_argument("--sensing-radius", type=float, default=D.sensing_radius, help="r_ci (default: %(default)s)")
    p.add_argument("--disturbed-share", type=float, default=D.disturbed_share,
                   help="share of agents with a disturbance, at least one if > 0 (default: %(default)s)")
    p.add_argument("--disturbance-amplitude", type=float, default=D.disturbance_amplitude,
                   help="largest amplitude of one sinusoid in m/s; 0: none (default: %(default)s)")
    p.add_argument("--duration", type=float, default=D.duration, help="simulated seconds (default: %(default)s)")
    p.add_argument("--rate", type=float, default=D.rate_hz, help="control rate in Hz (default: %(default)s)")
    p.add_argument("--method", choices=METHODS, default=D.method, help="default: %(default)s")
    p.add_argument("--controller", choices=LAWS, default=D.law, help="default: %(default)s")
    args = p.parse_args(argv)
    if args.seed < 0:
        raise ScenarioError("--seed", f"must be >= 0, got {args.seed}")
    opt = GeneratorOptions(
        edge_min=args.edge_length[0], edge_max=args.edge_length[1], split_share=args.split_share,
        perturbation=args.perturbation, safety_radius=args.safety_radius, sensing_radius=args.sensing_radius,
        disturbed_share=args.disturbed_share, disturbance_amplitude=args.disturbance_amplitude,
        duration=args.duration, rate_hz=args.rate, method=args.method, law=args.controller)
    command = canonical_command(p, args)
    text, sc, g = generate(args.agents, args.dimension, args.seed, opt, name=args.name, header=command)
    if args.out is None:
        sys.stdout.write(text)
        return cli.EXIT_OK
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}: {sc.n} agents in {sc.m}D, {sc.formation.l} edges "
          f"({g.n_splits} edge splits in {len(g.moves)} Henneberg moves), "
          f"{len({int(i) // sc.m for i in sc.disturbance.index})} disturbed agents", file=sys.stderr)
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
