#!/usr/bin/env python3
"""Recover a bag whose recorder was killed hard: copy every complete record (everything up to
the recorder's last flush) of its .mcap into a new, complete bag directory."""
import argparse
from pathlib import Path

from ppc_formation_ros import cli
from ppc_formation_ros.bag.reader import mcap_path, recover


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("bag", help="the damaged bag directory or .mcap")
    p.add_argument("out", help="new bag directory to create")
    args = p.parse_args(argv)
    src = mcap_path(args.bag)
    if not src.exists():
        return cli.bad_input(f"{args.bag}: no .mcap found")
    if Path(args.out).exists():
        return cli.bad_input(f"{args.out}: already exists")
    n = recover(src, Path(args.out))
    print(f"recovered {n} messages from {src} into {args.out}")
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
