"""The house rules a reader relies on: the core is pure, imports run one way."""
import ast

from conftest import ROOT

PKG = ROOT / "ppc_formation_ros" / "ppc_formation_ros"
ROS_MODULES = ("rclpy", "geometry_msgs", "sensor_msgs", "rosgraph_msgs", "std_msgs", "diagnostic_msgs",
               "builtin_interfaces", "ppc_formation_msgs_py", "mcap", "matplotlib")


def imports_of(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module
        elif isinstance(node, ast.ImportFrom) and node.level > 1:
            yield "..(outside core)"


def test_core_never_imports_ros_messages_or_plotting():
    files = list((PKG / "core").glob("*.py"))
    assert len(files) >= 8
    for f in files:
        for name in imports_of(f):
            assert not name.startswith(ROS_MODULES), f"{f.name} imports {name}"
            assert name != "..(outside core)", f"{f.name} imports from outside core/"
            assert not name.startswith("ppc_formation_ros.") or name.startswith("ppc_formation_ros.core"), \
                f"{f.name} imports {name}, outside core/"
