"""The modelled channel delay through ROS (issue 11): the world holds each measurement and
command for its delay; in lockstep the delays are whole steps drawn from the core's own seeded
arrays, so the offline `sampled` method with the same channel stays an exact oracle."""
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIG
from ppc_formation_ros.core.channel import Channel
from ppc_formation_ros.core.scenario import load_scenario
from ppc_formation_ros.core.simulate import simulate
from ppc_formation_ros.launcher import run_formation

pytestmark = pytest.mark.ros


def test_lockstep_with_a_jittered_delay_equals_the_offline_method_with_the_same_channel(tmp_path):
    base = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", duration=1.0, frame_seed=5)
    sc = base.with_overrides(channel=Channel(delay_s=0.003, jitter_s=0.001, seed=4))
    said = []
    res = run_formation(sc, "lockstep", tmp_path / "run", plots=False, report=said.append)
    assert res.exit_code == 0, "\n".join(said)
    z = np.load(Path(tmp_path / "run" / "trajectory.npz"))
    assert np.max(np.abs(z["q"] - simulate(sc).q)) <= 1e-9
    # and the delay is really applied: the undelayed run is far from it
    assert np.max(np.abs(z["q"] - simulate(base).q)) > 1e-3
    assert res.summary["channel_delay_ms"] == 3.0 and res.summary["channel_jitter_ms"] == 1.0


def test_a_lockstep_delay_that_is_not_whole_steps_is_refused_before_anything_starts(tmp_path):
    from ppc_formation_ros.core.errors import ScenarioError

    sc = load_scenario(CONFIG / "pentagon.yaml").with_overrides(method="sampled", rate_hz=100.0, duration=1.0,
                                                                channel=Channel(delay_s=0.005))
    with pytest.raises(ScenarioError, match="whole number"):
        run_formation(sc, "lockstep", tmp_path / "run", plots=False)
    assert not (tmp_path / "run").exists()
