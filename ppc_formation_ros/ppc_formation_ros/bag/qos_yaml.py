"""QoS profiles as rosbag2 writes them (`offered_qos_profiles`, enum strings as in
rmw/src/qos_string_conversions.c), and back to rclpy profiles for replay."""
from __future__ import annotations

import yaml

INFINITE = {"sec": 9223372036, "nsec": 854775807}
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown", 5: "best_available"}


def _duration(d) -> dict:
    ns = d.nanoseconds
    if ns <= 0 or ns >= 2 ** 63 - 1:
        return dict(INFINITE)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def profile_dict(qos) -> dict:
    return {
        "history": _HISTORY[int(qos.history)], "depth": int(qos.depth),
        "reliability": _RELIABILITY[int(qos.reliability)], "durability": _DURABILITY[int(qos.durability)],
        "deadline": _duration(qos.deadline), "lifespan": _duration(qos.lifespan),
        "liveliness": _LIVELINESS[int(qos.liveliness)],
        "liveliness_lease_duration": _duration(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def profiles_yaml(profiles: list[dict]) -> str:
    return yaml.safe_dump(profiles, sort_keys=False)


#: discovery does not carry a writer's history, so recorded profiles say `history: unknown,
#: depth: 0` (rosbag2 writes the same); replay then publishes KEEP_LAST with this depth
REPLAY_DEPTH = 1000


def rclpy_profile(d: dict):
    """An rclpy QoSProfile from one recorded profile (for replay): the recorded reliability,
    durability, deadline, lifespan and liveliness; an unknown history becomes KEEP_LAST
    REPLAY_DEPTH. Any bag's profile is taken: Jazzy's rosbag2 writes the policies as strings,
    Humble's as their enum numbers; a policy missing or unknown is ROS's default (reliable,
    volatile, automatic), a duration that is not {sec, nsec} infinite."""
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

    def dur(x):
        if not isinstance(x, dict) or x == INFINITE:
            return Duration()
        sec, nsec = x.get("sec"), x.get("nsec")
        if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in (sec, nsec)):
            return Duration()
        return Duration(seconds=sec, nanoseconds=nsec)

    def policy(table: dict, key: str, default: int) -> int:
        v = d.get(key)
        if isinstance(v, int) and not isinstance(v, bool):
            return v if v in table else default
        return next((k for k, name in table.items() if name == v), default)

    depth = d.get("depth")
    depth = depth if isinstance(depth, int) and not isinstance(depth, bool) else 0
    history = policy(_HISTORY, "history", 3)
    known = history in (1, 2) and depth > 0
    return QoSProfile(
        history=HistoryPolicy(history) if known else HistoryPolicy.KEEP_LAST, depth=depth if known else REPLAY_DEPTH,
        reliability=ReliabilityPolicy(policy(_RELIABILITY, "reliability", 1)),
        durability=DurabilityPolicy(policy(_DURABILITY, "durability", 2)),
        deadline=dur(d.get("deadline")), lifespan=dur(d.get("lifespan")),
        liveliness=LivelinessPolicy(policy(_LIVELINESS, "liveliness", 1)),
        liveliness_lease_duration=dur(d.get("liveliness_lease_duration")),
        avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)))
