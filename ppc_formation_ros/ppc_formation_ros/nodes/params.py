"""Declaring parameters with descriptors, in one place (every node's parameters are read-only:
they describe the scenario, which does not change during a run)."""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node


def declare(node: Node, name: str, default, description: str, *, min_value=None, max_value=None,
            dynamic_typing: bool = False):
    desc = ParameterDescriptor(description=description, read_only=True, dynamic_typing=dynamic_typing)
    if min_value is not None or max_value is not None:
        if isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(min_value if min_value is not None else -1e308),
                to_value=float(max_value if max_value is not None else 1e308), step=0.0)]
        elif isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(min_value if min_value is not None else -2**62),
                                               to_value=int(max_value if max_value is not None else 2**62), step=0)]
    return node.declare_parameter(name, default, desc).value


def reject_changes(node: Node) -> None:
    """Refuse every runtime change with a clear reason (read_only already does; this names why)."""
    def cb(params):
        names = ", ".join(p.name for p in params if p.name != "use_sim_time")
        if names:
            return SetParametersResult(successful=False, reason=f"{names}: fixed for the run (scenario data)")
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(cb)


@dataclass(frozen=True)
class Param:
    """One row of a node's parameter table: its name, default (which gives its type), what it
    means, and an optional range."""

    name: str
    default: object
    description: str
    min_value: float | int | None = None
    max_value: float | int | None = None


def declare_table(node: Node, table) -> SimpleNamespace:
    """Declare every row of `table` (read-only, with its descriptor); their values by name."""
    return SimpleNamespace(**{p.name: declare(node, p.name, p.default, p.description, min_value=p.min_value,
                                              max_value=p.max_value) for p in table})
