from pathlib import Path

import pytest

from ppc_formation_ros.core.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "config"


@pytest.fixture(scope="session")
def pentagon():
    return load_scenario(CONFIG / "pentagon.yaml")


@pytest.fixture(scope="session")
def tetrahedron():
    return load_scenario(CONFIG / "tetrahedron.yaml")


@pytest.fixture(scope="session")
def maneuver():
    return load_scenario(CONFIG / "maneuver.yaml")
