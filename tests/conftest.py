from pathlib import Path

import pytest

from ppc_formation_ros.core.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "config"
#: the tests this run will run, after -k and -m (for fixtures that prepare their tests' runs)
SELECTED = pytest.StashKey[list]()


@pytest.hookimpl(trylast=True)  # after the deselection by -k and -m
def pytest_collection_modifyitems(config, items):
    config.stash[SELECTED] = list(items)


def selected_here(request) -> list[str]:
    """The names of this run's tests (after -k and -m) in the module of the fixture's `request`."""
    return [item.name for item in request.config.stash[SELECTED] if item.module is request.module]


@pytest.fixture(scope="session")
def pentagon():
    return load_scenario(CONFIG / "pentagon.yaml")


@pytest.fixture(scope="session")
def tetrahedron():
    return load_scenario(CONFIG / "tetrahedron.yaml")


@pytest.fixture(scope="session")
def maneuver():
    return load_scenario(CONFIG / "maneuver.yaml")


@pytest.fixture(autouse=True, scope="session")
def _dask_scratch_in_pytest_tmp(tmp_path_factory):
    """Dask's LocalCluster keeps its workers' scratch space in temporary-directory (default:
    the system's /tmp/dask-scratch-space, left behind); the tests' clusters use pytest's."""
    try:
        import dask
    except ImportError:
        yield
        return
    with dask.config.set({"temporary-directory": str(tmp_path_factory.mktemp("dask"))}):
        yield
