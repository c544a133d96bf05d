"""scripts/animate_run.py makes a GIF from a bag and nothing else (no ROS processes here: the bag
is written from an offline run with the recorder's own BagWriter and CDR serialization)."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIG, ROOT


@pytest.fixture(scope="module")
def bag_only(tmp_path_factory):
    """A directory holding nothing but a bag of a short offline pentagon run (/world/poses and
    the run metadata, as the recorder writes them)."""
    from rclpy.serialization import serialize_message

    from ppc_formation_msgs_py import convert, frames, qos, topics
    from ppc_formation_ros.bag.qos_yaml import profile_dict
    from ppc_formation_ros.bag.writer import BagWriter
    from ppc_formation_ros.core.scenario import load_scenario
    from ppc_formation_ros.core.simulate import simulate
    from ppc_formation_ros.launcher.parameters import run_description

    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", rate_hz=100.0, duration=1.5)
    traj = simulate(sc)
    bag = tmp_path_factory.mktemp("only") / "bag"
    w = BagWriter(bag)
    w.add_run_metadata((CONFIG / "pentagon.yaml").read_text(), run_description(sc, "lockstep"))
    w.add_topic(topics.WORLD_POSES, "geometry_msgs/msg/PoseArray", [profile_dict(qos.STATE)])
    eye = [np.eye(2)] * sc.n
    for t, q in zip(traj.t, traj.q):
        ns = convert.time_to_ns(t)
        w.write(topics.WORLD_POSES, serialize_message(convert.poses_to_msg(convert.ns_to_stamp(ns), frames.WORLD, q, eye)),
                ns, ns)
    w.close()
    return bag, traj


def _animate(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "animate_run.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_animate_run_writes_a_gif_with_the_asked_frames_and_size(bag_only, tmp_path):
    from PIL import Image

    bag, _ = bag_only
    out = tmp_path / "anim.gif"
    r = _animate(bag, "--out", out, "--frames", "12", "--dpi", "50", "--fps", "5")
    assert r.returncode == 0, r.stderr
    assert "[animate] frame 12/12" in r.stdout and "12 frames" in r.stdout
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 12
        assert im.size == (round(4.2 * 50), round(5.4 * 50))  # one column: figsize (4.2, 5.4) in at 50 dpi
        assert im.info["duration"] == 200  # ms per frame at 5 fps
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=float)
        im.seek(11)
        last = np.asarray(im.convert("RGB"), dtype=float)
    assert np.abs(first - last).mean() > 0.5  # the picture moves


def test_two_bags_side_by_side_and_bad_input(bag_only, tmp_path):
    from PIL import Image

    bag, _ = bag_only
    out = tmp_path / "two.gif"
    r = _animate(bag, bag.parent, "--out", out, "--frames", "3", "--dpi", "40")
    assert r.returncode == 0, r.stderr
    with Image.open(out) as im:
        assert im.n_frames == 3 and im.size == (round(8.4 * 40), round(5.4 * 40))
    for args, needle in (((tmp_path / "nope",), "no such file"), ((bag, "--out", tmp_path / "x.avi"), ".gif or .mp4"),
                         ((bag, "--frames", "0"), "--frames")):
        r = _animate(*args)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_frame_indices_cover_the_run_evenly():
    from ppc_formation_ros.analysis.animation import frame_indices

    ks = frame_indices(151, 12)
    assert ks[0] == 0 and ks[-1] == 150 and len(ks) == 12 and np.all(np.diff(ks) > 0)
    assert list(frame_indices(5, 100)) == [0, 1, 2, 3, 4]
