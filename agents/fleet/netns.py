"""Several hosts on one machine: network namespaces joined by veth links, and the network
faults injected into them (partition, packet loss) with nftables.

:class:`Hosts` builds one namespace per host (``A``, ``B``, ``C``) and a hub namespace holding
a bridge; every host has a veth link to the bridge with the address ``10.77.0.<k>/24``
(``A`` is ``.1``), the hub ``10.77.0.254``. Each namespace has its own loopback. Nothing is
routed to the machine's own network: traffic stays inside the namespaces. Names carry the
creating process's pid and a random tag, so parallel runs never collide, and a run that was
killed before it could clean up is cleaned up by the next one (:func:`clean_stale`).

Faults are nftables tables (``inet clusterspace_fault``) inside one host's namespace:
:meth:`Hosts.partition` drops everything but loopback both ways, :meth:`Hosts.loss` drops P%
of what arrives (``numgen random mod 100 < P``), :meth:`Hosts.heal` removes the table.

Everything here shells out to ``ip`` (iproute2), ``nft`` and ``/run/netns``; it needs root (or
CAP_NET_ADMIN and CAP_SYS_ADMIN). :func:`check_tools` says clearly what is missing.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import secrets
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

from agents.core import procs

__all__ = [
    "FAKETIME_LIB",
    "HOSTS",
    "HUB_ADDRESS",
    "RTO_MIN",
    "Hosts",
    "NetnsError",
    "check_tools",
    "clean_stale",
    "clock_env",
    "host_address",
]

#: The hosts a harness builds, in order (robots are spread over them round robin).
HOSTS: tuple[str, ...] = ("A", "B", "C")
#: The private /24 used inside the namespaces.
SUBNET = "10.77.0"
#: The hub's address on the bridge (an observer there reaches every host).
HUB_ADDRESS = f"{SUBNET}.254"
#: libfaketime (Debian package ``faketime``), preloaded to shift a host's clock.
FAKETIME_LIB = Path("/usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1")
#: Minimum TCP retransmission timeout on the hosts' links (iproute2 syntax).
RTO_MIN = "10ms"
#: The nftables table a fault lives in.
FAULT_TABLE = "clusterspace_fault"

_PREFIX = "csnet"
_NAME_RE = re.compile(rf"^{_PREFIX}-(?P<pid>\d+)-[0-9a-f]+-(?P<host>\w+)$")
_CLONE_NEWNET = 0x40000000


class NetnsError(RuntimeError):
    """Namespaces cannot be built or driven (missing tool, no permission, ...)."""


def host_address(host: str) -> str:
    """The address of ``host`` (``A`` is ``10.77.0.1``)."""
    if host not in HOSTS:
        raise NetnsError(f"host must be one of {', '.join(HOSTS)}, got {host!r}")
    return f"{SUBNET}.{HOSTS.index(host) + 1}"


def _run(cmd: Sequence[str], *, stdin: str | None = None, check: bool = True,
         ) -> subprocess.CompletedProcess[str]:
    try:
        res = subprocess.run(list(cmd), input=stdin, capture_output=True, text=True,
                             timeout=20)
    except FileNotFoundError:
        raise NetnsError(f"{cmd[0]} is not installed (launch_scripts/_netdeps.sh installs "
                         "iproute2, nftables and faketime)") from None
    if check and res.returncode != 0:
        raise NetnsError(f"{' '.join(cmd)} failed ({res.returncode}): "
                         f"{(res.stderr or res.stdout).strip()}")
    return res


def check_tools(*, clock: bool = False) -> None:
    """Fail with a clear reason if the harness cannot run here.

    Raises
    ------
    NetnsError
        Naming the missing tool, library or permission.
    """
    deps = Path(__file__).resolve().parents[2] / "launch_scripts" / "_netdeps.sh"
    need = shutil.which("ip") is None or shutil.which("nft") is None or (
        clock and not FAKETIME_LIB.exists())
    if need and deps.exists() and os.geteuid() == 0:
        subprocess.run(["bash", str(deps)], check=False, timeout=600)  # install what is missing
    for tool in ("ip", "nft"):
        if shutil.which(tool) is None:
            raise NetnsError(f"{tool} is not installed (run launch_scripts/_netdeps.sh, or "
                             "apt-get install -y iproute2 nftables)")
    if clock and not FAKETIME_LIB.exists():
        raise NetnsError(f"{FAKETIME_LIB} is missing (run launch_scripts/_netdeps.sh, or "
                         "apt-get install -y faketime)")
    if os.geteuid() != 0:
        raise NetnsError("network namespaces need root (ip netns add); run as root")


def clock_env(offset: float) -> dict[str, str]:
    """Environment that shifts a process's wall clock by ``offset`` s (libfaketime; the
    monotonic clock is left alone)."""
    return {"LD_PRELOAD": str(FAKETIME_LIB), "FAKETIME": f"{offset:+.6f}",
            "FAKETIME_DONT_FAKE_MONOTONIC": "1", "FAKETIME_NO_CACHE": "1"}


def _namespaces() -> list[str]:
    res = _run(["ip", "netns", "list"], check=False)
    return [line.split()[0] for line in res.stdout.splitlines() if line.strip()]


def _kill_in(ns: str) -> None:
    """SIGKILL every process left in namespace ``ns`` (only ours run there)."""
    for _ in range(3):
        res = _run(["ip", "netns", "pids", ns], check=False)
        pids = [int(p) for p in res.stdout.split() if p.isdigit() and int(p) != os.getpid()]
        if not pids:
            return
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 2.0
        while any(procs.alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.02)


def clean_stale() -> list[str]:
    """Delete the namespaces of harness runs whose process is gone (killed before it could
    clean up); return their names."""
    gone = []
    for ns in _namespaces():
        m = _NAME_RE.match(ns)
        if m is not None and not procs.alive(int(m["pid"])):
            _kill_in(ns)
            _run(["ip", "netns", "del", ns], check=False)
            gone.append(ns)
    return gone


class Hosts:
    """Three hosts as network namespaces on a bridge; a context manager that removes all of
    it (processes in it included) on exit.

    Parameters
    ----------
    hosts : sequence of str
        Host names (default :data:`HOSTS`).
    rto_min : str or None, default :data:`RTO_MIN`
        Minimum TCP retransmission timeout set on the hosts' routes (iproute2 syntax, for
        example ``"10ms"``), or None to leave the kernel's default (200 ms) as a LAN whose
        settings nobody tuned has it.
    thin_linear_timeouts : bool, default True
        Set ``net.ipv4.tcp_thin_linear_timeouts`` on every host: a stream with fewer than 4
        segments in flight (a fleet's 20 Hz states) retransmits a lost segment up to 6 times
        at the same timeout instead of doubling it each time, so a few losses in a row stall
        it for tens of milliseconds, not for longer than a lease (``bench/lossy_link.py``).
        False leaves the kernel's default (off).
    """

    def __init__(self, hosts: Sequence[str] = HOSTS, *, rto_min: str | None = RTO_MIN,
                 thin_linear_timeouts: bool = True) -> None:
        if rto_min is not None and not re.fullmatch(r"[0-9]+(ms|s|us)?", rto_min):
            raise NetnsError(f"rto_min must be a time such as '10ms', got {rto_min!r}")
        self.rto_min = rto_min
        self.thin_linear_timeouts = thin_linear_timeouts
        tag = f"{_PREFIX}-{os.getpid()}-{secrets.token_hex(2)}"
        self.hosts = tuple(hosts)
        self.names = {h: f"{tag}-{h}" for h in self.hosts}
        self.hub = f"{tag}-hub"
        self.built: list[str] = []
        self.faults: dict[str, str] = {}  # host -> what is injected there
        self._home: int | None = None

    # ---------------------------------------------------------------------------- life
    def __enter__(self) -> Hosts:
        self.up()
        return self

    def __exit__(self, *exc: object) -> None:
        self.down()

    def up(self) -> None:
        """Build the namespaces, the bridge and the links.

        Raises
        ------
        NetnsError
            If a tool is missing or a step fails (what was built is removed again).
        """
        check_tools()
        clean_stale()
        try:
            self._add(self.hub)
            _run(["ip", "-n", self.hub, "link", "add", "br0", "type", "bridge"])
            _run(["ip", "-n", self.hub, "addr", "add", f"{HUB_ADDRESS}/24", "dev", "br0"])
            _run(["ip", "-n", self.hub, "link", "set", "br0", "up"])
            for h in self.hosts:
                ns = self.names[h]
                self._add(ns)
                port = f"h{h.lower()}"
                _run(["ip", "-n", self.hub, "link", "add", port, "type", "veth", "peer",
                      "name", "eth0", "netns", ns])
                _run(["ip", "-n", self.hub, "link", "set", port, "master", "br0", "up"])
                _run(["ip", "-n", ns, "addr", "add", f"{host_address(h)}/24", "dev", "eth0"])
                _run(["ip", "-n", ns, "link", "set", "eth0", "up"])
                # a LAN's round trip is far below a millisecond: Linux's default minimum
                # retransmission timeout (200 ms, doubling) would let one segment lost twice
                # outlast a 500 ms lease (unless the kernel's default is asked for)
                if self.rto_min is not None:
                    _run(["ip", "-n", ns, "route", "replace", f"{SUBNET}.0/24", "dev",
                          "eth0", "proto", "kernel", "scope", "link", "src",
                          host_address(h), "rto_min", self.rto_min])
                if self.thin_linear_timeouts:
                    self.set_thin_linear_timeouts(h, True)
        except BaseException:
            self.down()
            raise

    def set_thin_linear_timeouts(self, host: str, on: bool) -> None:
        """Turn ``net.ipv4.tcp_thin_linear_timeouts`` on or off in ``host``'s namespace."""
        _run([*self.exec_prefix(host), "sh", "-c",
              f"echo {int(on)} > /proc/sys/net/ipv4/tcp_thin_linear_timeouts"])

    def tcp_settings(self, host: str) -> dict[str, str | bool | None]:
        """What ``host``'s namespace has now, read back from the kernel.

        Returns
        -------
        dict
            ``rto_min``: the route's minimum retransmission timeout as ``ip route`` prints it
            (None: the kernel's default); ``thin_linear_timeouts``: the sysctl's value.
        """
        route = _run(["ip", "-n", self.names[host], "route", "show", f"{SUBNET}.0/24"]).stdout
        m = re.search(r"rto_min (?:lock )?(\S+)", route)
        lto = _run([*self.exec_prefix(host), "cat",
                    "/proc/sys/net/ipv4/tcp_thin_linear_timeouts"]).stdout.strip()
        return {"rto_min": m[1] if m else None, "thin_linear_timeouts": lto == "1"}

    def _add(self, ns: str) -> None:
        _run(["ip", "netns", "add", ns])
        self.built.append(ns)
        _run(["ip", "-n", ns, "link", "set", "lo", "up"])

    def down(self) -> None:
        """Kill what runs in the namespaces and delete them (their links go with them)."""
        self.leave()
        for ns in reversed(self.built):
            _kill_in(ns)
            _run(["ip", "netns", "del", ns], check=False)
        self.built.clear()
        self.faults.clear()

    # ----------------------------------------------------------------------- processes
    def exec_prefix(self, host: str) -> list[str]:
        """The command prefix that runs a command on ``host`` (``hub`` for the hub)."""
        ns = self.hub if host == "hub" else self.names.get(host)
        if ns is None:
            raise NetnsError(f"no host {host!r}; have {', '.join(self.hosts)}")
        return ["ip", "netns", "exec", ns]

    def enter(self, host: str = "hub") -> None:
        """Move the calling thread into ``host``'s network namespace (threads it starts from
        now on are there too). Do it before any network session is opened."""
        ns = self.hub if host == "hub" else self.names[host]
        libc = ctypes.CDLL(None, use_errno=True)
        if self._home is None:
            self._home = os.open("/proc/self/ns/net", os.O_RDONLY)
        fd = os.open(f"/run/netns/{ns}", os.O_RDONLY)
        try:
            if libc.setns(fd, _CLONE_NEWNET) != 0:
                raise NetnsError(f"setns into {ns}: {os.strerror(ctypes.get_errno())}")
        finally:
            os.close(fd)

    def leave(self) -> None:
        """Move the calling thread back to the namespace it came from."""
        if self._home is None:
            return
        libc = ctypes.CDLL(None, use_errno=True)
        libc.setns(self._home, _CLONE_NEWNET)
        os.close(self._home)
        self._home = None

    # -------------------------------------------------------------------------- faults
    def _nft(self, host: str, ruleset: str) -> None:
        _run([*self.exec_prefix(host), "nft", "-f", "-"], stdin=ruleset)

    def partition(self, host: str) -> None:
        """Drop every packet to and from ``host`` but its loopback."""
        self.heal(host)
        self._nft(host, f"""table inet {FAULT_TABLE} {{
  chain input {{ type filter hook input priority 0; policy accept; iifname != "lo" counter drop; }}
  chain output {{ type filter hook output priority 0; policy accept;
    oifname != "lo" counter drop; }}
}}
""")
        self.faults[host] = "partition"

    def loss(self, host: str, percent: float) -> None:
        """Drop ``percent`` % of the packets ``host`` receives on its link."""
        if not 0 <= percent <= 100:
            raise NetnsError(f"loss: percent must be within 0..100, got {percent}")
        self.heal(host)
        self._nft(host, f"""table inet {FAULT_TABLE} {{
  chain input {{ type filter hook input priority 0; policy accept;
    iifname != "lo" numgen random mod 100 < {round(percent)} counter drop; }}
}}
""")
        self.faults[host] = f"loss {percent:g}%"

    def dropped(self, host: str) -> int:
        """Packets the fault on ``host`` dropped so far (0 without a fault)."""
        if host not in self.faults:
            return 0
        out = _run([*self.exec_prefix(host), "nft", "list", "table", "inet", FAULT_TABLE],
                   check=False).stdout
        return sum(int(m) for m in re.findall(r"counter packets (\d+)", out))

    def heal(self, host: str) -> int:
        """Remove whatever fault ``host`` has; return the packets it dropped."""
        n = self.dropped(host)
        if host in self.faults:
            _run([*self.exec_prefix(host), "nft", "delete", "table", "inet", FAULT_TABLE],
                 check=False)
            del self.faults[host]
        return n

    def ruleset(self, host: str) -> str:
        """``nft list ruleset`` of ``host`` (what is injected there)."""
        return _run([*self.exec_prefix(host), "nft", "list", "ruleset"]).stdout

    def namespaces(self) -> Iterator[str]:
        """Every namespace built, hub first."""
        yield from self.built

    def env_for(self, clock: Mapping[str, float], host: str) -> dict[str, str]:
        """Environment additions of a process on ``host`` (its clock shift, if any)."""
        off = clock.get(host)
        return clock_env(off) if off else {}
