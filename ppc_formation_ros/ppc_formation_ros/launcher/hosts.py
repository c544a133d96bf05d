"""Emulated hosts: K Linux network namespaces on one machine, joined by veth links to a bridge,
so that a run crosses a real network stack (UDP between hosts, never shared memory), with
real packet loss from nftables (docs/multi_host.md).

Layout of one run (every name carries the run's id, `ppc<pid>x<seq>`, so parallel runs never
collide; addresses are reused across runs because each run has its own bridge):
- namespace `<id>br` holds the bridge `br0`;
- namespace `<id>h<k>` (k = 0..K-1) is host k: `lo`, and `eth0` with 198.18.0.<k+1>/24
  (198.18.0.0/15 is reserved for benchmarking by RFC 2544, never a real network), linked by a
  veth pair to port `h<k>` of the bridge. There is no default route: nothing can leave the
  bridge. A multicast route on eth0 carries SUBNET discovery.
- with loss P %: in each host, an nftables rule on output drops P % of the UDP packets leaving
  eth0 (`numgen random`), with a counter that the summary reports.

`Hosts` is a context manager: leaving it, by any path, kills every process left in the
namespaces and deletes them (the veth links and the rules go with them). A launcher killed
with SIGKILL cannot clean up: the next `Hosts` removes namespaces whose launcher is dead.
"""
from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import time

PREFIX = "ppc"
NETWORK = "198.18.0.0/24"  # inside 198.18.0.0/15
MAX_HOSTS = 254  # 198.18.0.1 .. 198.18.0.254: .255 is the /24's broadcast address
_seq = itertools.count()
_NAME = re.compile(rf"^{PREFIX}(\d+)x\d+(br|h\d+)$")


class HostsUnavailable(RuntimeError):
    """This machine cannot emulate hosts (no root, no `ip` or `nft`, or a kernel without veth,
    bridges or nf_tables): bad input, exit 2."""


def missing_requirements(loss_pct: float) -> str | None:
    """One line saying what --hosts needs and this machine lacks, or None."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "--hosts needs root (it creates network namespaces)"
    if shutil.which("ip") is None:
        return "--hosts needs the `ip` command (Debian package iproute2)"
    if loss_pct > 0 and shutil.which("nft") is None:
        return "--loss-pct needs the `nft` command (Debian package nftables; `make test` installs it as root)"
    if not os.path.isdir("/proc/self/ns") or not os.path.exists("/proc/self/ns/net"):
        return "--hosts needs network namespace support in the kernel"
    probe = f"{PREFIX}{os.getpid()}probe"  # root in a container may still lack the capability
    made = _ip("netns", "add", probe, check=False)
    _ip("netns", "del", probe, check=False)
    if made.returncode != 0:
        return f"--hosts cannot create network namespaces here: {made.stderr.strip() or 'ip netns add failed'}"
    return None


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def our_namespaces() -> list[str]:
    """The namespaces of every run (ours or another's) on this machine."""
    out = _ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line and _NAME.match(line.split()[0])]


def _kill_namespace_processes(ns: str) -> None:
    for _ in range(3):
        pids = [int(p) for p in _ip("netns", "pids", ns, check=False).stdout.split()]
        if not pids:
            return
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.1)


def delete_namespace(ns: str) -> None:
    _kill_namespace_processes(ns)
    _ip("netns", "del", ns, check=False)


def remove_stale(report=print) -> None:
    """Delete the namespaces of runs whose launcher process is gone (it was SIGKILLed)."""
    for ns in our_namespaces():
        pid = int(_NAME.match(ns).group(1))
        if pid != os.getpid() and not _pid_alive(pid):
            report(f"hosts: removing namespace {ns} left by a launcher (pid {pid}) that no longer runs")
            delete_namespace(ns)


class Hosts:
    """K emulated hosts for one run (see the module docstring)."""

    def __init__(self, k: int, loss_pct: float = 0.0, report=print):
        if k < 2:
            raise ValueError(f"--hosts: need at least 2 hosts (the world's and one for agents), got {k}")
        if not 0.0 <= loss_pct < 100.0:
            raise ValueError(f"--loss-pct: must be in [0, 100), got {loss_pct:g}")
        self.k = k
        self.loss_pct = float(loss_pct)
        self.report = report
        self.run_id = f"{PREFIX}{os.getpid()}x{next(_seq)}"
        self.bridge = f"{self.run_id}br"
        self.names = [f"{self.run_id}h{i}" for i in range(k)]
        self._created: list[str] = []

    def address(self, host: int) -> str:
        return f"198.18.0.{host + 1}"

    def exec_prefix(self, host: int) -> list[str]:
        return ["ip", "netns", "exec", self.names[host]]

    def __enter__(self) -> "Hosts":
        remove_stale(self.report)
        try:
            self._create()
        except subprocess.CalledProcessError as err:  # a kernel without veth, bridges or nf_tables
            self.remove()
            raise HostsUnavailable(f"--hosts could not build its emulated network: `{' '.join(err.cmd)}` failed: "
                              f"{(err.stderr or '').strip() or f'exit code {err.returncode}'}") from None
        except BaseException:
            self.remove()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.remove()

    def _add_namespace(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self._created.append(ns)

    def _create(self) -> None:
        self._add_namespace(self.bridge)
        _ip("-n", self.bridge, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.bridge, "link", "set", "br0", "up")
        for i, ns in enumerate(self.names):
            self._add_namespace(ns)
            _ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", f"h{i}", "netns", self.bridge)
            _ip("-n", self.bridge, "link", "set", f"h{i}", "master", "br0")
            _ip("-n", self.bridge, "link", "set", f"h{i}", "up")
            _ip("-n", ns, "addr", "add", f"{self.address(i)}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")  # SUBNET discovery's multicast
            if self.loss_pct > 0:
                self._add_loss(ns)

    def _nft(self, ns: str, *args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", ns, "nft", *args], capture_output=True, text=True, check=True)

    def _add_loss(self, ns: str) -> None:
        # numgen gives 0..9999, so the share is exact to 0.01 %
        below = int(round(self.loss_pct * 100))
        self._nft(ns, "add", "table", "inet", "ppc")
        self._nft(ns, "add", "chain", "inet", "ppc", "out", "{ type filter hook output priority 0; }")
        self._nft(ns, "add", "rule", "inet", "ppc", "out", "oifname", "eth0", "meta", "l4proto", "udp",
                  "counter", "numgen", "random", "mod", "10000", "<", str(below), "counter", "drop")

    def traffic(self) -> list[dict]:
        """Per host: UDP packets leaving eth0 (before loss) and dropped by the loss rule, and
        the link's own packet counts."""
        out = []
        for ns in self.names:
            row = {"host": ns}
            link = json.loads(_ip("-n", ns, "-s", "-j", "link", "show", "eth0").stdout)[0]["stats64"]
            row.update(tx_packets=link["tx"]["packets"], rx_packets=link["rx"]["packets"],
                       tx_bytes=link["tx"]["bytes"])
            if self.loss_pct > 0:
                rules = json.loads(self._nft(ns, "-j", "list", "chain", "inet", "ppc", "out").stdout)["nftables"]
                counters = [e["counter"] for r in rules if "rule" in r for e in r["rule"]["expr"] if "counter" in e]
                row.update(udp_packets=counters[0]["packets"], udp_dropped=counters[1]["packets"])
            out.append(row)
        return out

    def remove(self) -> None:
        for ns in reversed(self._created):
            delete_namespace(ns)
        self._created.clear()
