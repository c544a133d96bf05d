"""How the launcher starts a node: through the installed console script when this package runs
from an install (a colcon workspace: `<prefix>/lib/ppc_formation_ros/<name>`, what
`ros2 run ppc_formation_ros <name>` starts), else as `sys.executable -m <module>` (the source
tree, as the Makefile's venv puts it on the path)."""
from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = "ppc_formation_ros"


def installed_lib_dir() -> Path | None:
    """`<prefix>/lib/ppc_formation_ros` when this package was imported from
    `<prefix>/lib/pythonX.Y/site-packages` and that directory holds the console scripts."""
    pkg = Path(__file__).parent.parent  # launcher/ -> ppc_formation_ros/
    if pkg.parent.name not in ("site-packages", "dist-packages"):
        return None
    lib = pkg.parents[3] / "lib" / PACKAGE
    return lib if lib.is_dir() else None


def node_command(module: str) -> list[str]:
    """The command that starts `module` (e.g. ppc_formation_ros.nodes.agent, entry point `agent`)."""
    lib = installed_lib_dir()
    exe = lib / module.rsplit(".", 1)[-1] if lib is not None else None
    if exe is not None and exe.exists():
        return [str(exe)]
    return [sys.executable, "-m", module]
