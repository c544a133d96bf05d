#!/usr/bin/env python3
"""Recover a bag whose recorder was killed hard: copy every complete record (everything up to
the recorder's last flush) of its .mcap into a new, complete bag directory.

A chunk whose CRC fails (a byte changed in a copy) is left out, and the chunks after it kept;
the line says what was left out and why.

Exit 0: recovered (NEW_BAG is a complete bag); 1: nothing to recover (no complete message;
nothing is written); 2: bad input (not MCAP, no .mcap, NEW_BAG exists)."""
import argparse
import sys
from pathlib import Path

from ppc_formation_ros.cli import common as cli
from ppc_formation_ros.bag.reader import recover
from ppc_formation_ros.bag.validate import DATA_CRC_FAILED, BagError, check_magic, locate


def main(argv=None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="the damaged bag directory or .mcap")
    p.add_argument("out", help="new bag directory to create")
    args = p.parse_args(argv)
    bag = locate(args.bag, metadata=False)  # metadata.yaml is what a hard kill leaves out
    if len(bag.files) != 1:
        raise BagError(bag.path, f"holds {len(bag.files)} .mcap files; give the one to recover")
    src = bag.files[0]
    complete = check_magic(src)
    out = Path(args.out)
    if out.exists():
        raise BagError(out, "already exists")
    r = recover(src, out)
    left = []  # what was left out, and why
    if r.skipped:  # their CRC failed (or their bytes did not decompress): not trusted
        at = ", ".join(map(str, r.skipped[:4])) + (", ..." if len(r.skipped) > 4 else "")
        left.append(f"{len(r.skipped)} chunk{'s' if len(r.skipped) > 1 else ''} whose CRC failed (at byte {at})")
    if r.orphans:
        left.append(f"{r.orphans} messages whose channel was known only from a chunk left out")
    if r.unverified:
        left.append(f"{r.unverified} messages outside chunks, as the data section's CRC failed")
    if r.messages == 0:
        why = (f"no complete message before the cut ({r.cut})" if r.cut and r.cut != DATA_CRC_FAILED and not left
               else "it holds no message" if not left else "every message was left out")
        print(f"error: {src}: nothing to recover: {why}{''.join(f'; left out {x}' for x in left)}; nothing written",
              file=sys.stderr)
        return cli.EXIT_FAILED
    cut = r.cut if r.cut != DATA_CRC_FAILED else None  # reported below, with what it left out
    how = "the file was complete" if complete and cut is None else f"the rest is cut: {cut or 'no footer'}"
    how += "".join(f"; left out {x}" for x in left)
    print(f"recovered {r.messages} messages on {r.topics} topic{'s' if r.topics != 1 else ''} from {src} "
          f"into {out} ({how})")
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
