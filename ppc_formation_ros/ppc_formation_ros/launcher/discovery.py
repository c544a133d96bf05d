"""Discovery for a run: LOCALHOST while it holds, else a Fast DDS Discovery Server of its own.

With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, rmw_fastrtps probes only 32 participants per
host (`maxInitialPeersRange`, no variable raises it), and rclpy makes one participant per
process: past 32 processes, some never meet (shared/notes/field.md). Past that, the launcher
starts `fast-discovery-server` (shipped in the venv by the ros-fastrtps wheel) on 127.0.0.1, on
a port of the run's own, and gives every process ROS_DISCOVERY_SERVER. Tools that must see
the whole graph (the world, which counts the leader's links; the recorder, which discovers
topics; test probes) are super clients (ROS_SUPER_CLIENT=TRUE); a plain client learns only
the endpoints that match its own. The run's unique ROS_DOMAIN_ID still separates it from others.
"""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

from ..core.feasibility import RESEND_S
from .processes import die_with_parent

#: Participants (processes) that LOCALHOST discovery is sure to connect on one host.
LOCALHOST_MAX_PROCESSES = 32
MODES = ("auto", "localhost", "server", "subnet")

#: Participants (processes) one domain holds on one host. Each process's participant starts
#: at participant id 0 and, while a port is taken, tries the next id's: its metatraffic unicast
#: port (`metatraffic_port`), and its user port one above. Fast DDS gives up after
#: `mutation_tries` (100 by default): of 105 bare rclpy processes on one domain, 4 had no
#: metatraffic port and were deaf to discovery, which is why a recorded n = 100 run with one
#: process per agent (102 processes) never started. The 250 ports of a domain hold 120 ids;
#: more tries would take the next domain's ports.
PORT_BASE, PORTS_PER_DOMAIN, FIRST_UNICAST_OFFSET, PARTICIPANT_ID_GAIN = 7400, 250, 10, 2
MAX_PROCESSES_PER_DOMAIN = (PORTS_PER_DOMAIN - FIRST_UNICAST_OFFSET) // PARTICIPANT_ID_GAIN
MUTATION_TRIES = MAX_PROCESSES_PER_DOMAIN - 1
FAST_DDS_MUTATION_TRIES = 100  # its default, which a network run's profiles (PROFILES_XML) keep


def metatraffic_port(domain: int, participant_id: int) -> int:
    """The RTPS well-known metatraffic unicast port of a participant id (the user port is one above)."""
    return PORT_BASE + PORTS_PER_DOMAIN * domain + FIRST_UNICAST_OFFSET + PARTICIPANT_ID_GAIN * participant_id


def max_processes(how: str) -> int:
    """Processes of one domain that can share this machine under discovery `how`: the
    loopback profiles raise `mutation_tries`, a network run keeps Fast DDS's default."""
    return MAX_PROCESSES_PER_DOMAIN if how in ("localhost", "server") else FAST_DDS_MUTATION_TRIES + 1

def _duration_xml(ns: int) -> str:
    """A Fast DDS XML duration (nanosec must be below 1e9: a profile with more is refused, and
    a node given it hung in its start-up, deaf to SIGTERM)."""
    return f"<sec>{ns // 1_000_000_000}</sec><nanosec>{ns % 1_000_000_000}</nanosec>"


#: Fast DDS reliability timing for runs over a network (docs/multi_host.md): a lost packet
#: is resent after the writer's next heartbeat, 3 s by default, which stalls a lockstep run
#: for seconds per loss. Loaded as the default profiles (FASTRTPS_DEFAULT_PROFILES_FILE);
#: the rmw takes the timing from them without RMW_FASTRTPS_USE_QOS_FROM_XML.
#: The period is the feasibility analysis's resend time (core/feasibility.RESEND_S), one value.
HEARTBEAT_PERIOD_NS = int(round(RESEND_S * 1e9))
PROFILES_XML = f"""<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="ppc_formation_writer" is_default_profile="true">
      <times>
        <initialHeartbeatDelay><sec>0</sec><nanosec>1000000</nanosec></initialHeartbeatDelay>
        <heartbeatPeriod>{_duration_xml(HEARTBEAT_PERIOD_NS)}</heartbeatPeriod>
        <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      </times>
    </data_writer>
    <data_reader profile_name="ppc_formation_reader" is_default_profile="true">
      <times>
        <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
      </times>
    </data_reader>
  </profiles>
</dds>
"""


#: A run on one machine talks UDP over the loopback interface only, never Fast DDS's shared
#: memory: there one SIGKILLed or stalled reader holds its writers' buffers and stalls their
#: other readers for 0.3-1 s (eProsima/Fast-DDS#5469; docs/reliability.md). Under
#: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps installs shared memory + UDP itself
#: (FASTDDS_BUILTIN_TRANSPORTS and XML transports are then ignored), so loopback_env asks for
#: SUBNET, where rmw_fastrtps keeps the profile's participant as it is, and the profile does what
#: LOCALHOST does on UDP alone: sockets on 127.0.0.1 only, discovery by unicast to 127.0.0.1's
#: ports of the domain (as many participants as LOCALHOST_MAX_PROCESSES), no multicast.
#: Socket buffers asked for (the kernel caps them at net.core.rmem_max / wmem_max): with the
#: default 208 KiB, a lockstep pentagon's recorder lost 0.4 % of its datagrams to a full buffer.
LOOPBACK_SOCKET_BUFFER = 4 * 1024 * 1024
_LOOPBACK_TRANSPORT = f"""    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ppc_formation_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>{LOCALHOST_MAX_PROCESSES}</maxInitialPeersRange>
        <sendBufferSize>{LOOPBACK_SOCKET_BUFFER}</sendBufferSize>
        <receiveBufferSize>{LOOPBACK_SOCKET_BUFFER}</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
"""


#: How long a reliable writer of a run on one machine ignores NACKs of a sample it has just
#: sent. Fast DDS's default, 0, arms a timer per sample and reader that fires at once: each
#: write woke the process's event thread (dds.ev) to expire it, and that thread then waited for
#: the writer's lock that the writing thread still held. In a lockstep pentagon that was 7.8
#: event-thread wake-ups per step in the world and 3.2 in each agent, and the world's executor
#: thread was preempted 7.3 times a step. A pending timer is not re-armed, so with 50 ms it
#: fires at most 20 times a second per reader (266 wake-ups a second in the world, against
#: 8 879). What it costs: a NACK that comes within 50 ms of the sample's send is ignored, and the
#: sample is resent after the next heartbeat instead. On one machine a sample is lost only to a
#: full socket buffer, and a reader asks for it again only when a heartbeat comes (every
#: loopback_heartbeat_ns). A run over a network (PROFILES_XML) keeps Fast DDS's 0: there,
#: repairs within its 5 ms heartbeat matter more (docs/performance.md).
NACK_SUPPRESSION_NS = 50_000_000
#: How often a reliable writer of a run on one machine sends its readers a heartbeat while they
#: have not acknowledged everything (Fast DDS's default is 3 s): at most this (1 s), for the
#: largest runs. Only a heartbeat's answer tells a writer what its readers hold, and the Fast DDS
#: of our wheels (2.14.5) sends none when asked to wait for acknowledgements (2.14.6 does:
#: eProsima/Fast-DDS#6098), so every such wait at a run's end lasts until the next periodic one
#: (docs/performance.md has the figures).
LOOPBACK_HEARTBEAT_PERIOD_NS = 1_000_000_000
#: ... and at least this (100 ms), for a run of few agents; in between, this much per agent
#: (loopback_heartbeat_ns): 100 ms for the pentagon, 400 ms at n = 20, 1 s from n = 50. Each
#: period costs every writer with unacknowledged samples a heartbeat to each reader and the
#: readers' answers: shorter periods at large n cost steps/s, longer ones at small n the end's
#: wait (docs/performance.md).
LOOPBACK_HEARTBEAT_MIN_NS = 100_000_000
LOOPBACK_HEARTBEAT_PER_AGENT_NS = 20_000_000


def loopback_heartbeat_ns(agents: int) -> int:
    """The heartbeat period of a run of `agents` agents on this machine."""
    return min(LOOPBACK_HEARTBEAT_PERIOD_NS,
               max(LOOPBACK_HEARTBEAT_MIN_NS, LOOPBACK_HEARTBEAT_PER_AGENT_NS * int(agents)))


def _loopback_profiles(name: str, builtin: str, rtps: str = "",
                       heartbeat_ns: int = LOOPBACK_HEARTBEAT_PERIOD_NS) -> str:
    """A profiles file whose default participant (`name`) is on the loopback transport alone;
    `builtin` goes inside its <builtin>, `rtps` before it; its writers' heartbeat period."""
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
{_LOOPBACK_TRANSPORT}    <participant profile_name="{name}" is_default_profile="true">
      <rtps>
{rtps}        <builtin>
{builtin}          <mutation_tries>{MUTATION_TRIES}</mutation_tries>
        </builtin>
        <userTransports><transport_id>ppc_formation_loopback</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <data_writer profile_name="ppc_formation_loopback_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>{_duration_xml(heartbeat_ns)}</heartbeatPeriod>
        <nackSupressionDuration>{_duration_xml(NACK_SUPPRESSION_NS)}</nackSupressionDuration>
      </times>
    </data_writer>
  </profiles>
</dds>
"""


_NO_MULTICAST = "          <avoid_builtin_multicast>true</avoid_builtin_multicast>\n"
_LOCALHOST_PEERS = """\
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
"""
#: A participant of a run on one machine announces itself this many times, this often, from
#: its start (Fast DDS: 5 times every 100 ms, then every 3 s). A participant does not answer
#: one it has just discovered: a process that comes up after another's first announcements is
#: heard at once, but hears the other only at its next announcement. Two probe processes started
#: 2 s apart matched 1.5 s after the second was up with the defaults, 10-94 ms with 30 every
#: 100 ms; about one small run in 75 waited 2.4-2.7 s for its start so (docs/performance.md).
#: 3 s covers the start of a run on one machine, and the 3 s period the
#: rest (a restarted agent, on the port of the process it replaces, which the others still
#: know, hears them at once: docs/reliability.md). Each announcement is one
#: datagram to each of LOCALHOST_MAX_PROCESSES ports, read by each live participant: every
#: 250 ms, not 100, keeps that under 0.1 of a core while 25 processes start.
INITIAL_ANNOUNCEMENTS = 12
INITIAL_ANNOUNCEMENT_PERIOD_NS = 250_000_000
_LOCALHOST_ANNOUNCEMENTS = f"""\
          <discovery_config>
            <initialAnnouncements>
              <count>{INITIAL_ANNOUNCEMENTS}</count>
              <period>{_duration_xml(INITIAL_ANNOUNCEMENT_PERIOD_NS)}</period>
            </initialAnnouncements>
          </discovery_config>
"""


def loopback_profiles_xml(agents: int) -> str:
    """The profiles of a run of `agents` agents with LOCALHOST's unicast discovery."""
    return _loopback_profiles("ppc_formation_loopback", _LOCALHOST_ANNOUNCEMENTS + _NO_MULTICAST + _LOCALHOST_PEERS,
                              heartbeat_ns=loopback_heartbeat_ns(agents))


#: How often a Discovery Server of a run on one machine and its clients run their discovery
#: rounds (Fast DDS's clientAnnouncementPeriod, 450 ms by default). Each step of a client's
#: meeting with the run waits for one: an agent restarted in a real-time pentagon on a Discovery
#: Server rejoins in about 0.4 s with 100 ms, 1 s with the default; large runs start no slower,
#: and an idle server sends nothing at this period (docs/performance.md, docs/reliability.md).
SERVER_SYNC_PERIOD_NS = 100_000_000
_SERVER_SYNC = f"<clientAnnouncementPeriod>{_duration_xml(SERVER_SYNC_PERIOD_NS)}</clientAnnouncementPeriod>"


def server_client_profiles_xml(agents: int) -> str:
    """A run past LOCALHOST_MAX_PROCESSES, with a Discovery Server of its own: the same loopback
    UDP transport and no initial peers; ROS_DISCOVERY_SERVER makes each participant (SIMPLE in
    the profile) a client of the server, which Fast DDS does for a SIMPLE participant itself.
    Its discovery rounds are SERVER_SYNC_PERIOD_NS apart."""
    return _loopback_profiles("ppc_formation_loopback",
                              f"          <discovery_config>{_SERVER_SYNC}</discovery_config>\n" + _NO_MULTICAST,
                              heartbeat_ns=loopback_heartbeat_ns(agents))


#: The GUID prefix of server id 0, the one a client expects at the first (here the only)
#: address of ROS_DISCOVERY_SERVER
SERVER_GUID_PREFIX = "44.53.00.5f.45.50.52.4f.53.49.4d.41"


def server_profiles_xml(port: int) -> str:
    """The run's Discovery Server: on the loopback transport above, listening on 127.0.0.1:port
    with its buffers. Without it, `fast-discovery-server -l 127.0.0.1` bound 0.0.0.0 with the
    kernel's default 208 KiB buffer, and dropped 6 863 datagrams while 51 processes started.
    Its discovery rounds are SERVER_SYNC_PERIOD_NS apart, as its clients'."""
    return _loopback_profiles("ppc_formation_discovery_server", f"""\
          <discovery_config><discoveryProtocol>SERVER</discoveryProtocol>{_SERVER_SYNC}</discovery_config>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address><port>{port}</port></udpv4></locator>
          </metatrafficUnicastLocatorList>
""", rtps=f"        <prefix>{SERVER_GUID_PREFIX}</prefix>\n")


def loopback_env(env: dict, profiles: Path, *, agents: int, server: bool = False) -> dict:
    """The environment of a run of `agents` agents on this machine alone: UDP on
    127.0.0.1 only, with LOCALHOST's unicast discovery (loopback_profiles_xml) or, with `server`,
    for the clients of a Discovery Server of the run's own (server_client_profiles_xml; the
    server's address is added by DiscoveryServer.client_env). Written to `profiles`."""
    profiles.parent.mkdir(parents=True, exist_ok=True)
    profiles.write_text(server_client_profiles_xml(agents) if server else loopback_profiles_xml(agents))
    return dict(env, FASTRTPS_DEFAULT_PROFILES_FILE=str(profiles), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")


def choose(mode: str, processes: int) -> str:
    """'localhost' or 'server' for a run of `processes` ROS processes."""
    if mode not in MODES:
        raise ValueError(f"discovery: must be one of {list(MODES)}, got {mode!r}")
    if mode == "auto":
        return "server" if processes > LOCALHOST_MAX_PROCESSES else "localhost"
    if mode == "subnet" and processes > 0:
        return "subnet"
    return mode


def network_env(env: dict, profiles: Path, server: str | None = None) -> dict:
    """The environment of a launch whose parts meet over a network: SUBNET discovery (or the
    given Discovery Server, HOST:PORT), and the reliability timing above (written to
    `profiles`)."""
    profiles.parent.mkdir(parents=True, exist_ok=True)
    profiles.write_text(PROFILES_XML)
    out = dict(env, FASTRTPS_DEFAULT_PROFILES_FILE=str(profiles))
    if server:
        out["ROS_DISCOVERY_SERVER"] = server
        out.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
    else:
        out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    return out


def super_client(env: dict) -> dict:
    """The environment of a node that must see the whole graph: with a Discovery Server, a
    super client; otherwise unchanged."""
    return dict(env, ROS_SUPER_CLIENT="TRUE") if env.get("ROS_DISCOVERY_SERVER") else env


def server_executable() -> str:
    exe = Path(sys.prefix, "bin", "fast-discovery-server")
    return str(exe) if exe.exists() else (shutil.which("fast-discovery-server") or "")


def _library_path() -> str:
    """The wheel's server binary needs the venv's lib/ and every bundled *.libs folder."""
    site = Path(sys.prefix, "lib", f"python{sys.version_info.major}.{sys.version_info.minor}", "site-packages")
    parts = [str(Path(sys.prefix, "lib"))] + sorted(str(p) for p in site.glob("*.libs"))
    old = os.environ.get("LD_LIBRARY_PATH")
    return ":".join(parts + ([old] if old else []))


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _udp_port_bound(port: int) -> bool:
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        time.sleep(0.5)  # no procfs: give the server a moment
        return True
    return any(line.split()[1].endswith(f":{port:04X}") for line in lines)


class DiscoveryServer:
    """A Fast DDS Discovery Server on 127.0.0.1 for one run; its output goes to `log`, its
    configuration (server_profiles_xml) next to it (.xml)."""

    def __init__(self, log: Path):
        exe = server_executable()
        if not exe:
            raise RuntimeError("fast-discovery-server is not installed (it ships with the ros-fastrtps wheel)")
        self.port = _free_udp_port()
        self.log = log
        self.config = log.with_suffix(".xml")
        self.config.write_text(server_profiles_xml(self.port))
        env = dict(os.environ, LD_LIBRARY_PATH=_library_path())
        fh = open(log, "w")
        self.popen = subprocess.Popen([exe, "-x", str(self.config)], env=env,
                                      stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      start_new_session=True, preexec_fn=die_with_parent)
        fh.close()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:  # ready once its UDP port is bound
            if self.popen.poll() is not None:
                raise RuntimeError(f"the discovery server exited with code {self.popen.returncode}: "
                                   f"{log.read_text(errors='replace').strip()[-300:]}")
            if _udp_port_bound(self.port):
                return
            time.sleep(0.02)
        self.stop()
        raise RuntimeError(f"the discovery server did not open 127.0.0.1:{self.port} within 10 s (log: {log})")

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def client_env(self, env: dict, super_client: bool = False) -> dict:
        out = dict(env, ROS_DISCOVERY_SERVER=self.address)
        if super_client:
            out["ROS_SUPER_CLIENT"] = "TRUE"
        else:
            out.pop("ROS_SUPER_CLIENT", None)
        return out

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
