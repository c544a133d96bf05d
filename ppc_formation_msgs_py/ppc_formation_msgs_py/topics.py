"""Topic names. Absolute names are built here and nowhere else.

| topic | type | from -> to |
|---|---|---|
| /clock | rosgraph_msgs/msg/Clock | world -> all |
| /world/poses | geometry_msgs/msg/PoseArray | world -> tools (and the leader) |
| /agent_<i>/neighbors | sensor_msgs/msg/PointCloud2 | world -> agent i |
| /agent_<i>/cmd_vel | geometry_msgs/msg/TwistStamped | agent i -> world |
| /agent_<L>/feedforward | geometry_msgs/msg/TwistStamped | leader -> agent L |
| /agent_<i>/edges | sensor_msgs/msg/PointCloud2 | agent i -> tools (its view of its edges) |
| /diagnostics | diagnostic_msgs/msg/DiagnosticArray | all nodes -> tools (funnel exits, dropped input, stale data, dropped teleop commands) |
| /recorder/ready | std_msgs/msg/Empty (never published) | its publisher exists once the recorder hears every world topic |
| /formation/markers | visualization_msgs/msg/MarkerArray | markers node -> RViz, Foxglove (frame `world`) |
| /formation/cmd_vel | geometry_msgs/msg/Twist | teleop -> leader (world frame v_d, realtime runs) |

The lab interface (`--interface lab`, docs/robots.md): the world is robots and a motion capture.

| topic | type | from -> to |
|---|---|---|
| /<robot>/pose | geometry_msgs/msg/PoseStamped (frame `world`) | world -> the pose bridges of the robot and its neighbours |
| /<robot>/cmd_vel | geometry_msgs/msg/TwistStamped (frame `base_link`) or Twist | robot's pose bridge -> world |
| /agent_<i>/neighbors, /agent_<i>/cmd_vel | as above | pose bridge <-> agent i |
"""

CLOCK = "/clock"
WORLD_POSES = "/world/poses"
DIAGNOSTICS = "/diagnostics"
RECORDER_READY = "/recorder/ready"
FORMATION_MARKERS = "/formation/markers"
FORMATION_CMD_VEL = "/formation/cmd_vel"

# relative names, resolved under the agent's namespace /agent_<i>
NEIGHBORS = "neighbors"
CMD_VEL = "cmd_vel"
FEEDFORWARD = "feedforward"
EDGES = "edges"


def agent_namespace(agent: int) -> str:
    if isinstance(agent, bool) or not isinstance(agent, int) or agent < 1:
        raise ValueError(f"agent ids are integers >= 1, got {agent!r}")
    return f"/agent_{agent}"


def neighbors(agent: int) -> str:
    return f"{agent_namespace(agent)}/{NEIGHBORS}"


def cmd_vel(agent: int) -> str:
    return f"{agent_namespace(agent)}/{CMD_VEL}"


def feedforward(agent: int) -> str:
    return f"{agent_namespace(agent)}/{FEEDFORWARD}"


def edges(agent: int) -> str:
    return f"{agent_namespace(agent)}/{EDGES}"


def robot_pose(robot: str) -> str:
    """The lab interface: a robot's pose (motion capture, or odometry), /<robot>/pose."""
    return f"/{robot}/pose"


def robot_cmd_vel(robot: str) -> str:
    """The lab interface: a robot's command, /<robot>/cmd_vel."""
    return f"/{robot}/{CMD_VEL}"


#: the pose bridge's node name, in its agent's namespace
POSE_BRIDGE = "pose_bridge"
#: the agent node's name, in its namespace
AGENT = "agent"


def node_of_agent(agent: int, name: str = AGENT) -> str:
    """The fully qualified name of agent i's node `name` (the agent, or its pose bridge)."""
    return f"{agent_namespace(agent)}/{name}"
