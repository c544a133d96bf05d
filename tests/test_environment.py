"""launcher/environment: what isolates a run, without starting ROS."""
import os

from ppc_formation_ros.launcher import environment
from ppc_formation_ros.launcher.environment import isolated_env, unique_domain


def test_domain_locks_are_exclusive_and_their_directory_is_shared_like_tmp(tmp_path, monkeypatch):
    """The lock directory is sticky and writable by every user: the first user's 0755 directory
    made every other user's run fail with Permission denied."""
    monkeypatch.setattr(environment, "LOCK_DIR", tmp_path / "domains")
    with unique_domain() as a, unique_domain() as b:
        assert a != b
    assert (tmp_path / "domains").stat().st_mode & 0o7777 == 0o1777


def test_a_run_is_always_on_fast_dds_whatever_the_user_exported(monkeypatch):
    """Its isolation (the XML profiles, the Discovery Server, LOCALHOST) is Fast DDS's: an
    exported rmw_cyclonedds_cpp would have discovered on the LAN."""
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    monkeypatch.setenv("ROS_DISCOVERY_SERVER", "10.0.0.1:11811")
    env = isolated_env(7)
    assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp" and env["ROS_DOMAIN_ID"] == "7"
    assert "ROS_DISCOVERY_SERVER" not in env and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert os.environ["RMW_IMPLEMENTATION"] == "rmw_cyclonedds_cpp"  # the launcher's own is untouched


def test_every_profile_a_run_writes_is_well_formed_with_every_nanosec_below_a_second():
    """Fast DDS refuses a duration whose nanosec reaches 1e9, and a node given such a profile hung
    in its start-up, deaf to SIGTERM: every duration goes through discovery._duration_xml."""
    import xml.etree.ElementTree as ET

    from ppc_formation_ros.launcher import discovery

    assert discovery._duration_xml(1_500_000_000) == "<sec>1</sec><nanosec>500000000</nanosec>"
    profiles = [discovery.PROFILES_XML, discovery.server_profiles_xml(40_000)]
    profiles += [f(n) for f in (discovery.loopback_profiles_xml, discovery.server_client_profiles_xml)
                 for n in (0, 5, 23, 99, 100, 250)]  # every heartbeat period, 100 ms to 1 s
    for text in profiles:
        root = ET.fromstring(text.encode())
        for e in root.iter():  # the profiles' own namespace taken off, to find them by name
            e.tag = e.tag.rpartition("}")[2]
        durations = [d for d in root.iter() if d.find("nanosec") is not None]
        assert durations, "a profile without durations: this test no longer looks at them"
        for d in durations:
            assert 0 <= int(d.find("nanosec").text) < 1_000_000_000, (d.tag, d.find("nanosec").text)
            assert int(d.find("sec").text) >= 0, d.tag


def test_a_runs_heartbeat_period_grows_with_its_agents_from_100_ms_to_1_s():
    """discovery.loopback_heartbeat_ns: short for few agents (the wait for acknowledgements at
    a run's end lasts until the next heartbeat), long where the heartbeats of many agents' writers
    would cost steps (the measured trade-off is in its comment)."""
    from ppc_formation_ros.launcher import discovery

    periods = [discovery.loopback_heartbeat_ns(n) for n in (0, 5, 10, 20, 40, 100, 101, 400)]
    assert periods == sorted(periods) and periods[0] == discovery.LOOPBACK_HEARTBEAT_MIN_NS
    assert periods[1] == periods[0] and periods[-1] == periods[-3] == discovery.LOOPBACK_HEARTBEAT_PERIOD_NS
    assert periods[1] < periods[2] < periods[3] < periods[4] < periods[5]
    assert f"<heartbeatPeriod>{discovery._duration_xml(periods[3])}</heartbeatPeriod>" in \
        discovery.loopback_profiles_xml(20)
