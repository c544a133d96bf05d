#!/usr/bin/env python3
"""Measure and print (never assert): offline simulator speed, and, with --ros, the ROS system.

Figures on this shared machine are noisy; compare ratios measured in one run.
"""
import argparse
import time
from pathlib import Path

from ppc_formation_ros import cli
from ppc_formation_ros.core.scenario import load_scenario, random_formation_scenario
from ppc_formation_ros.core.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent


def offline(repeat: int) -> dict:
    pent = load_scenario(ROOT / "config" / "pentagon.yaml")
    out = {}
    walls = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        simulate(pent)
        walls.append(time.perf_counter() - t0)
    out["continuous pentagon 20 s, wall [s] (best of %d)" % repeat] = min(walls)
    for label, sc in (("sampled pentagon n=5 2D, 1 kHz", pent.with_overrides(method="sampled", duration=5.0)),
                      ("sampled random n=100 3D, 1 kHz", random_formation_scenario(100, 3, seed=1, duration=1.0))):
        best = max(r.meta["steps"] / r.meta["wall_time_s"] for r in (simulate(sc) for _ in range(repeat)))
        out[f"{label}, steps/s (best of {repeat})"] = best
    return out


def ros(duration: float) -> dict:
    """Lockstep steps per second of the multi-process pentagon, and the 2-process round trip."""
    import tempfile

    from ppc_formation_ros.pingpong import round_trips
    from ppc_formation_ros.run import run_formation

    out = {}
    rtt = round_trips(2000)
    out["ping-pong round trip, 2 processes, median [us]"] = rtt["median_us"]
    out["ping-pong round trip, 2 processes, p99 [us]"] = rtt["p99_us"]
    sc = load_scenario(ROOT / "config" / "pentagon.yaml").with_overrides(method="sampled", duration=duration)
    rates = {}
    for record in (False, True):
        with tempfile.TemporaryDirectory() as tmp:
            res = run_formation(sc, "lockstep", Path(tmp), plots=False, report=lambda m: None, record=record)
            if res.exit_code != 0:
                raise SystemExit("the ROS run failed:\n" + "\n".join(res.messages))
            rates[record] = res.summary["steps"] / res.summary["wall_time_s"]
            if record:
                import yaml

                meta = yaml.safe_load((Path(tmp) / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
                msgs = meta["message_count"]
    out["lockstep pentagon (6 processes), steps/s"] = rates[False]
    out["lockstep step time / round trip (ratio)"] = (1e6 / rates[False]) / rtt["median_us"]
    out["lockstep pentagon + recorder (7 processes), steps/s"] = rates[True]
    out["recording slow-down (steps/s without / with)"] = rates[False] / rates[True]
    out["recorder, messages/s (all topics)"] = msgs / (sc.steps / rates[True])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--no-ros", action="store_true", help="offline figures only")
    p.add_argument("--ros-duration", type=float, default=5.0, help="simulated seconds of the lockstep run")
    args = p.parse_args(argv)
    for k, v in offline(args.repeat).items():
        print(f"{k:<60} {v:12.4g}", flush=True)
    if not args.no_ros:
        for k, v in ros(args.ros_duration).items():
            print(f"{k:<60} {v:12.4g}", flush=True)
    return cli.EXIT_OK


if __name__ == "__main__":
    cli.run_main(main)
