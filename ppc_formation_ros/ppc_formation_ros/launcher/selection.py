"""Which parts of a run this launcher starts on this machine (`--nodes`), for runs that span
several machines: every machine runs the same command with its own selection and the same
--domain-id, and the parts meet over DDS (docs/multi_host.md).

Syntax: a comma-separated list of `world`, `leader`, `recorder` (with the markers node
when recording), `viewers` (the Foxglove bridge, and the markers node of a run not recorded)
and `agents:SPEC`, SPEC being `all` or ids and ranges separated by `+` or commas, e.g.
`world,leader,recorder` and `agents:1-3` or `agents:4,5`. `all` is everything (the default).
"""
from __future__ import annotations

from dataclasses import dataclass

PARTS = ("world", "leader", "recorder", "viewers")


@dataclass(frozen=True)
class Selection:
    world: bool = True
    leader: bool = True
    recorder: bool = True
    viewers: bool = True
    agents: frozenset = frozenset()

    @staticmethod
    def everything(n: int) -> "Selection":
        return Selection(agents=frozenset(range(1, n + 1)))

    @property
    def partial(self) -> bool:
        return not (self.world and self.leader and self.recorder and self.viewers)

    def is_everything(self, n: int) -> bool:
        return not self.partial and self.agents == frozenset(range(1, n + 1))

    def text(self) -> str:
        """The canonical --nodes string for this selection."""
        parts = [p for p in PARTS if getattr(self, p)]
        if self.agents:
            parts.append("agents:" + "+".join(_ranges(sorted(self.agents))))
        return ",".join(parts) or "none"

    @staticmethod
    def parse(text: str, n: int) -> "Selection":
        """Parse --nodes; ValueError with one line on bad input."""
        if text.strip() == "all":
            return Selection.everything(n)
        flags = dict.fromkeys(PARTS, False)
        agents: set[int] = set()
        in_agents = False
        for token in [t.strip() for t in text.split(",")]:
            if not token:
                raise ValueError(f"--nodes: empty item in {text!r}")
            if token.startswith("agents:"):
                in_agents = True
                token = token[len("agents:"):]
            elif token in flags:
                flags[token] = True
                in_agents = False
                continue
            elif not in_agents:
                raise ValueError(f"--nodes: unknown part {token!r} (one of {', '.join(PARTS)}, agents:SPEC)")
            for item in token.split("+"):
                agents |= _agent_ids(item, n)
        return Selection(**flags, agents=frozenset(agents))


def _agent_ids(item: str, n: int) -> set[int]:
    if item == "all":
        return set(range(1, n + 1))
    try:
        lo, _, hi = item.partition("-")
        a, b = int(lo), int(hi or lo)
    except ValueError:
        raise ValueError(f"--nodes: {item!r} is not an agent id or range like 1-3") from None
    if not 1 <= a <= b <= n:
        raise ValueError(f"--nodes: agents {item} outside 1..{n}")
    return set(range(a, b + 1))


def _ranges(ids: list[int]) -> list[str]:
    out, start = [], None
    for i, a in enumerate(ids):
        if start is None:
            start = a
        if i + 1 == len(ids) or ids[i + 1] != a + 1:
            out.append(str(start) if start == a else f"{start}-{a}")
            start = None
    return out


def split_over_hosts(n: int, hosts: int) -> list[Selection]:
    """Host 0: the world, the leader, the recorder and the viewers; the agents spread in
    consecutive blocks over hosts 1..hosts-1."""
    base, extra = divmod(n, hosts - 1)  # the first `extra` hosts take one agent more
    blocks, start = [], 1
    for h in range(hosts - 1):
        size = base + (h < extra)
        blocks.append(frozenset(range(start, start + size)))
        start += size
    return [Selection(agents=frozenset())] + [Selection(False, False, False, False, b) for b in blocks]
