"""--nodes: which parts of a run a launcher starts on this machine (launcher/selection.py)."""
import pytest

from ppc_formation_ros.launcher.selection import Selection, split_over_hosts


def test_parse_and_text_round_trip():
    s = Selection.parse("world,recorder,agents:1-3,5", 6)
    assert s.world and s.recorder and not s.leader and not s.viewers
    assert s.agents == {1, 2, 3, 5}
    assert s.text() == "world,recorder,agents:1-3+5"
    assert Selection.parse(s.text(), 6) == s
    assert Selection.parse("all", 4).is_everything(4)
    assert Selection.parse("agents:all", 3).agents == {1, 2, 3} and Selection.parse("agents:all", 3).partial


@pytest.mark.parametrize("text,match", [("world,", "empty item"), ("robots", "unknown part"),
                                        ("agents:0-2", "outside 1..5"), ("agents:x", "not an agent id"),
                                        ("agents:4-2", "outside")])
def test_bad_selections_say_what_is_wrong(text, match):
    with pytest.raises(ValueError, match=match):
        Selection.parse(text, 5)


@pytest.mark.parametrize("n,hosts", [(5, 2), (5, 3), (7, 4), (3, 4)])
def test_hosts_split_gives_every_agent_to_exactly_one_agent_host(n, hosts):
    sel = split_over_hosts(n, hosts)
    assert sel[0].world and sel[0].recorder and not sel[0].agents
    blocks = [s.agents for s in sel[1:]]
    assert all(not s.world and not s.leader for s in sel[1:])
    assert sorted(a for b in blocks for a in b) == list(range(1, n + 1))
    assert max(map(len, blocks)) - min(map(len, blocks)) <= 1
