"""Frame names: the world's fixed frame and each agent's rotated local frame."""

WORLD = "world"


def agent_frame(agent: int) -> str:
    """The frame of agent i: origin at q_i, rotation R_i (local -> world)."""
    return f"agent_{agent}"
