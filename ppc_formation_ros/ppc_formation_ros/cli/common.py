"""Shared pieces of the command-line front ends in scripts/ (argparse, errors, exit codes).

Exit codes: 0 success; 1 the run failed (e.g. the exact law left its funnel); 2 bad input
(a one-line message naming the field or the bag file, no traceback, nothing written).
"""
from __future__ import annotations

import argparse
import errno
import os
import signal
import sys

from ..bag.validate import BagError
from ..core.channel import Channel
from ..core.errors import ScenarioError
from ..core.laws import LAWS
from ..core.plant import KINDS as PLANTS
from ..core.robots import MODELS
from ..core.scenario import METHODS, Scenario, load_scenario

#: docs/conventions.md "Exit codes": 3 is a run whose control loop was lost (the robots stopped)
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_LOOP_LOST = 0, 1, 2, 3


def _number(text: str, above: float | None, at_least: float | None) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if x != x or x in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    if above is not None and not x > above:
        raise argparse.ArgumentTypeError(f"must be > {above:g}, got {text!r}")
    if at_least is not None and not x >= at_least:
        raise argparse.ArgumentTypeError(f"must be >= {at_least:g}, got {text!r}")
    return x


def positive(text: str) -> float:
    """argparse type: a finite number > 0 (NaN and inf pass every `< 0` check, so checked here)."""
    return _number(text, above=0.0, at_least=None)


def non_negative(text: str) -> float:
    """argparse type: a finite number >= 0."""
    return _number(text, above=None, at_least=0.0)


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr (`error: ...`) and exit 2."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"error: {message} (see {self.prog} --help)\n")


def add_scenario_args(p: argparse.ArgumentParser, methods: bool = True) -> None:
    p.add_argument("config", help="scenario YAML (see config/README.md)")
    p.add_argument("--controller", choices=LAWS, help="control law (default: the scenario's)")
    p.add_argument("--disturbance-scale", type=float, help="multiply the scenario's disturbance")
    if methods:
        p.add_argument("--method", choices=METHODS, help="continuous (scipy LSODA) or sampled (ZOH)")
    p.add_argument("--rate", type=float, help="control rate in Hz (sampled) / output rate (continuous)")
    p.add_argument("--duration", type=float, help="simulated seconds")
    p.add_argument("--delay-ms", type=float, help="modelled one-way delay of every measurement and command "
                   "(sampled and ROS runs; default: the scenario's channel, docs/conventions.md)")
    p.add_argument("--jitter-ms", type=float, help="seeded uniform jitter of that delay, +- ms")
    p.add_argument("--channel-seed", type=int, help="seed of the jitter")
    p.add_argument("--delay-bound-ms", type=float, help="the aware law's declared loop-delay bound (default: the "
                   "scenario's performance.delay_bound_ms; docs/sampled_data_law.md)")
    p.add_argument("--robot", choices=MODELS, help="robot model (default: the scenario's robot.model; docs/robots.md)")
    p.add_argument("--projection-distance", type=float, metavar="D",
                   help="a unicycle's projection distance d in m (default: the scenario's, else 5 %% of the mean edge)")
    p.add_argument("--plant", choices=PLANTS, help="kinematic, or MuJoCo physics (default: the scenario's plant)")


def scenario_from_args(args, method: str | None = None) -> Scenario:
    """Load and validate; raises ScenarioError with a one-line message. `method` is the one a
    front end without --method runs (the launcher: sampled)."""
    sc = load_scenario(args.config)
    ch = sc.channel
    delay, jitter, seed = (getattr(args, a, None) for a in ("delay_ms", "jitter_ms", "channel_seed"))
    if (delay, jitter, seed) != (None, None, None):
        ch = Channel(delay_s=ch.delay_s if delay is None else delay / 1e3,
                     jitter_s=ch.jitter_s if jitter is None else jitter / 1e3, seed=ch.seed if seed is None else seed)
    return sc.with_overrides(law=args.controller, disturbance_scale=args.disturbance_scale,
                             method=getattr(args, "method", None) or method, rate_hz=args.rate,
                             duration=args.duration, frame_seed=getattr(args, "frame_seed", None), channel=ch,
                             delay_bound_s=None if args.delay_bound_ms is None else args.delay_bound_ms / 1e3,
                             robot_model=getattr(args, "robot", None), plant=getattr(args, "plant", None),
                             projection_distance=getattr(args, "projection_distance", None))


def bad_input(err: Exception) -> int:
    print(f"error: {err}", file=sys.stderr)
    return EXIT_BAD_INPUT


def run_main(main) -> None:
    """Call main() and exit with its code; ScenarioError and BagError become exit 2, Ctrl-C
    exit 130. A file that cannot be written or read where the command line said (`--out` a file
    where a directory goes, a directory that exists, no permission) is one line too: exit 2,
    and exit 1 for a failure of the machine's (a full disk). Ctrl-C works even where the parent
    left SIGINT ignored (a shell starts a background job so, and its children inherit it): we
    restore Python's handler. A reader that leaves our output early (`| head`) ends us quietly
    with 141, as SIGPIPE would, not with a traceback."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        code = main()
        sys.stdout.flush()  # here, not at the interpreter's exit: a reader gone (`| head`) is caught below
    except (ScenarioError, BagError) as err:
        code = bad_input(err)
    except BrokenPipeError:  # `bag_info.py BAG --check | head`: the reader left, as SIGPIPE would end us
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nothing more to flush at exit
        except (OSError, ValueError, AttributeError):  # stdout is no file descriptor (a test's StringIO)
            pass
        code = 128 + signal.SIGPIPE
    except OSError as err:
        if err.filename is None:
            raise
        print(f"error: {err.filename}: {err.strerror or err}", file=sys.stderr)
        code = EXIT_BAD_INPUT if err.errno in _BAD_PATH else EXIT_FAILED
    except KeyboardInterrupt:
        code = 130
    sys.exit(code)


#: the errors of a path given on the command line (as opposed to the machine's, like ENOSPC)
_BAD_PATH = {errno.EEXIST, errno.EISDIR, errno.ENOTDIR, errno.ENOENT, errno.EACCES, errno.EPERM, errno.EROFS,
             errno.ENAMETOOLONG}


def write_sweep(out, title: str, intro: str, header: list[str], rows: list[str]) -> None:
    """A sweep's page (docs/rate_sweep.md, docs/delay_sweep.md): the title, the paragraph that
    says how it was produced, and the table (header cells, then the rows already formatted)."""
    from pathlib import Path

    table = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + rows
    Path(out).write_text(f"# {title}\n\n{intro}\n\n" + "\n".join(table) + "\n")
    print(f"wrote {out}")
