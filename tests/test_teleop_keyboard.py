"""The keyboard teleop's key map (teleop_twist_keyboard's layout as world directions) and its
refusal to run without a terminal."""
import subprocess
import sys

import numpy as np

from conftest import ROOT
from ppc_formation_ros.tools.teleop_keyboard import Command, on_key


def test_keys_set_the_direction_and_scale_the_speed():
    cmd = Command(speed=0.5)
    cmd = on_key(cmd, "i", 2.0)
    np.testing.assert_allclose(cmd.velocity, [0, 0.5, 0])
    cmd = on_key(cmd, "o", 2.0)
    np.testing.assert_allclose(cmd.velocity, [0.5 / np.sqrt(2), 0.5 / np.sqrt(2), 0])
    cmd = on_key(on_key(cmd, "q", 2.0), "l", 2.0)
    np.testing.assert_allclose(cmd.velocity, [0.55, 0, 0])
    assert on_key(cmd, "?", 2.0) == cmd  # unknown keys change nothing
    np.testing.assert_array_equal(on_key(cmd, "k", 2.0).velocity, [0, 0, 0])
    fast = Command((1, 0, 0), 1.9)
    assert on_key(fast, "q", 2.0).speed == 2.0  # never above --max-speed


def test_teleop_needs_a_terminal_and_good_options():
    for args, needle in (([], "terminal"), (["--speed", "-1"], "--speed"), (["--domain", "999"], "--domain")):
        r = subprocess.run([sys.executable, str(ROOT / "scripts" / "teleop.py"), *args], stdin=subprocess.DEVNULL,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
