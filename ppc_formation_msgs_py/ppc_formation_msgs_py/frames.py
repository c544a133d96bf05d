"""Frame names: the world's fixed frame and each agent's rotated local frame."""

WORLD = "world"
#: a robot's body frame (REP 105): its cmd_vel's frame in the lab interface
BASE_LINK = "base_link"


def agent_frame(agent: int) -> str:
    """The frame of agent i: origin at q_i, rotation R_i (local -> world)."""
    return f"agent_{agent}"
