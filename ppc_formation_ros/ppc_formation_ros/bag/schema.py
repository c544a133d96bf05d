"""`ros2msg` schemas in rosbag2's concatenation format, from the .msg files the wheels ship.

The root type's .msg text comes first; then every dependency, once, depth first, each preceded
by a line of 80 '=' and a line 'MSG: pkg/Type' (docs: rosbag2 message_definition_encoding).
"""
from __future__ import annotations

import re
import sys
from functools import lru_cache
from pathlib import Path

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
              "uint32", "int64", "uint64", "string", "wstring"}
_BOUNDED_STRING = re.compile(r"^w?string<=\d+$")


def share_dirs() -> list[Path]:
    """Where <pkg>/msg/*.msg live: the interpreter's share/ (the wheels), then AMENT_PREFIX_PATH."""
    import os

    dirs = [Path(sys.prefix) / "share"]
    dirs += [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return dirs


@lru_cache(maxsize=None)
def msg_text(pkg: str, name: str) -> str:
    for d in share_dirs():
        path = d / pkg / "msg" / f"{name}.msg"
        if path.exists():
            return path.read_text()
    raise FileNotFoundError(f"{pkg}/msg/{name}.msg not found under {[str(d) for d in share_dirs()]}")


def _dependencies(pkg: str, text: str) -> list[tuple[str, str]]:
    deps = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = line.split()[0]  # constants ("uint8 X=1") are primitives, so they drop out below
        base = re.sub(r"\[.*\]$", "", ftype)
        if base in PRIMITIVES or _BOUNDED_STRING.match(base):
            continue
        if "/" in base:
            parts = base.split("/")
            dep = (parts[0], parts[-1])
        else:
            dep = (pkg, base)
        if dep not in deps:
            deps.append(dep)
    return deps


@lru_cache(maxsize=None)
def ros2msg_schema(type_name: str) -> str:
    """Full ros2msg definition of e.g. 'geometry_msgs/msg/TwistStamped'."""
    pkg, _, name = type_name.split("/")
    root = msg_text(pkg, name)
    seen: list[tuple[str, str]] = []

    def visit(p, n):
        for dep in _dependencies(p, msg_text(p, n)):
            if dep not in seen:
                seen.append(dep)
                visit(*dep)

    visit(pkg, name)
    out = root
    for p, n in seen:
        out += "\n" + "=" * 80 + "\n" + f"MSG: {p}/{n}" + "\n" + msg_text(p, n)
    return out


def message_class(type_name: str):
    """The Python message class of e.g. 'geometry_msgs/msg/TwistStamped' (rosidl_runtime_py's
    get_message, which the wheels do not ship)."""
    import importlib

    pkg, sub, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)
