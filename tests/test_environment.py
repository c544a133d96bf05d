"""launcher/environment.isolated_env: what every process of a run inherits, whatever the shell had."""
from ppc_formation_ros.launcher.environment import TRANSPORTS, isolated_env


def test_a_run_is_isolated_and_udp_only_whatever_the_shell_set():
    shell = {"ROS_DOMAIN_ID": "0", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_LOCALHOST_ONLY": "1",
             "ROS_DISCOVERY_SERVER": "10.0.0.1:11811", "FASTDDS_BUILTIN_TRANSPORTS": "SHM", "HOME": "/x"}
    env = isolated_env(42, shell)
    assert env["ROS_DOMAIN_ID"] == "42" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] == TRANSPORTS == "UDPv4"  # never shared memory (docs/reliability.md)
    assert "ROS_LOCALHOST_ONLY" not in env and "ROS_DISCOVERY_SERVER" not in env
    assert env["HOME"] == "/x" and shell["FASTDDS_BUILTIN_TRANSPORTS"] == "SHM"  # the rest kept, the shell's dict untouched
