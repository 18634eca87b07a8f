"""Two test hosts on one machine: Linux network namespaces joined by veth, with a one-way delay
on each direction of the link.

    robot (10.231.0.1) ==veth== [link] ==veth== control (10.231.0.2)

Nothing here leaves the namespaces it creates: the only addresses are 10.231.0.1 and
10.231.0.2, inside them (and each namespace's own loopback); the root namespace gets no
address and no route.

The delay d (each direction, so a round trip of 2 d), by what the kernel has:
- `tc qdisc ... netem delay d` on each end of one veth pair (`robot` ↔ `control`), where the
  kernel has sch_netem;
- else a userspace netem: a third namespace `link` holds the far ends of two veth pairs and
  `python netns_hosts.py relay` copies every Ethernet frame from one to the other d later
  (AF_PACKET sockets, a FIFO queue per direction; the frames' checksum-offload state is
  carried with PACKET_VNET_HDR, since a veth leaves UDP checksums to be filled in), run at
  SCHED_FIFO 10 where granted so that the delay holds on a busy machine. The link adds its
  own copy time (tens of µs) to d = 0 too; a sweep compares the delays on the same link.

`NetnsHosts.create()` refuses with `NetnsUnavailableError` (the reason) where namespaces, veth or
the delay cannot be had; `close()` deletes every namespace (with them their veth ends) and
ends the relay, whatever was made. Names carry the pid (`ktc2h<pid>...`), and namespaces
left by a process that no longer exists are deleted first (`remove_stale`).
"""

from __future__ import annotations

import contextlib
import heapq
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROBOT_IP = "10.231.0.1"
CONTROL_IP = "10.231.0.2"
PREFIX = "ktc2h"
NETNS_DIR = Path("/var/run/netns")

SOL_PACKET = 263
PACKET_VNET_HDR = 15
ETH_P_ALL = 0x0003
VNET_HDR_LEN = 10  # struct virtio_net_hdr (no num_buffers)


class NetnsUnavailableError(RuntimeError):
    """This machine cannot make the two test hosts (the reason in the message)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and r.returncode != 0:
        raise NetnsUnavailableError(f"`ip {' '.join(args)}`: {r.stderr.strip() or r.returncode}")
    return r


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def kill_inside(ns: str) -> list[int]:
    """SIGKILL every process still in namespace `ns` (`ip netns pids`): a bringup killed
    by the test leaves its nodes (sessions of their own) running there, and deleting the
    namespace would not end them (seen: an inner loop an hour after its test)."""
    pids = [int(x) for x in _ip("netns", "pids", ns, check=False).stdout.split()]
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return pids


def remove_stale() -> list[str]:
    """Delete the namespaces of ours whose creating process is gone (a SIGKILLed test),
    with what still runs in them."""
    gone = []
    for p in NETNS_DIR.glob(f"{PREFIX}*") if NETNS_DIR.is_dir() else []:
        m = re.match(rf"{PREFIX}(\d+)", p.name)
        if m and not _pid_alive(int(m.group(1))):
            kill_inside(p.name)
            _ip("netns", "del", p.name, check=False)
            gone.append(p.name)
    return gone


def netns_inode(pid: int | str) -> int:
    """The network namespace of a process (or "self"), as the inode of /proc/PID/ns/net."""
    return os.stat(f"/proc/{pid}/ns/net").st_ino


@dataclass
class NetnsHosts:
    """The robot and control namespaces and the delayed link between them."""

    delay_ms: float = 0.0
    kind: str = "auto"  # auto | netem | relay
    tag: str = field(default_factory=lambda: str(os.getpid()))
    robot: str = ""
    control: str = ""
    link: str | None = None  # the relay's namespace
    delay_kind: str = ""  # what gives the delay: netem | relay
    _made: list[str] = field(default_factory=list)
    _root_links: list[str] = field(default_factory=list)
    _relay: subprocess.Popen | None = None

    def __post_init__(self) -> None:
        self.robot = f"{PREFIX}{self.tag}r"
        self.control = f"{PREFIX}{self.tag}c"
        if not 0.0 <= self.delay_ms <= 100.0:
            raise ValueError(f"delay_ms: {self.delay_ms}: 0 to 100 ms")

    # -- set-up --------------------------------------------------------------------------------
    def create(self) -> NetnsHosts:
        """Make the namespaces, the link and the delay; NetnsUnavailableError (everything made so
        far removed) where this machine refuses one of them."""
        if shutil.which("ip") is None:
            raise NetnsUnavailableError("no `ip` command (iproute2) on this machine")
        if os.geteuid() != 0:
            raise NetnsUnavailableError("network namespaces need root")
        try:
            remove_stale()
            self._netns(self.robot)
            self._netns(self.control)
            kind = self.kind
            if kind == "auto":
                kind = "netem" if netem_available() else "relay"
            if kind == "netem":
                self._netem_link()
            else:
                self._relay_link()
            self.delay_kind = kind
            self._wait_link()
        except BaseException:
            self.close()
            raise
        return self

    def _netns(self, name: str) -> None:
        _ip("netns", "del", name, check=False)  # a leftover of this very pid
        _ip("netns", "add", name)
        self._made.append(name)
        _ip("-n", name, "link", "set", "lo", "up")
        # no IPv6 (router solicitations, DAD): only the test's own IPv4 traffic on the link
        self.exec(name, ["sh", "-c", "echo 1 > /proc/sys/net/ipv6/conf/all/disable_ipv6; "
                                     "echo 1 > /proc/sys/net/ipv6/conf/default/disable_ipv6"],
                  check=False)

    def _veth(self, a: str, ns_a: str, b: str, ns_b: str) -> None:
        _ip("link", "add", a, "type", "veth", "peer", "name", b)
        self._root_links.append(a)  # until both ends have moved
        _ip("link", "set", a, "netns", ns_a)
        _ip("link", "set", b, "netns", ns_b)
        self._root_links.remove(a)
        for dev, ns in ((a, ns_a), (b, ns_b)):
            _ip("-n", ns, "link", "set", dev, "up")

    def _addresses(self, r_dev: str, c_dev: str) -> None:
        _ip("-n", self.robot, "addr", "add", f"{ROBOT_IP}/24", "dev", r_dev)
        _ip("-n", self.control, "addr", "add", f"{CONTROL_IP}/24", "dev", c_dev)

    def _netem_link(self) -> None:
        r_dev, c_dev = f"k{self.tag}r", f"k{self.tag}c"
        self._veth(r_dev, self.robot, c_dev, self.control)
        self._addresses(r_dev, c_dev)
        if self.delay_ms > 0:
            for ns, dev in ((self.robot, r_dev), (self.control, c_dev)):
                self.exec(ns, ["tc", "qdisc", "add", "dev", dev, "root", "netem", "delay",
                               f"{self.delay_ms * 1000:.0f}us"])

    def _relay_link(self) -> None:
        self.link = f"{PREFIX}{self.tag}l"
        self._netns(self.link)
        r_dev, c_dev = f"k{self.tag}r", f"k{self.tag}c"
        lr, lc = f"k{self.tag}lr", f"k{self.tag}lc"
        self._veth(r_dev, self.robot, lr, self.link)
        self._veth(c_dev, self.control, lc, self.link)
        self._addresses(r_dev, c_dev)
        cmd = ["ip", "netns", "exec", self.link, sys.executable, str(Path(__file__).resolve()),
               "relay", lr, lc, f"{self.delay_ms}"]
        self._relay = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       start_new_session=True, text=True)
        line = self._relay.stdout.readline() if self._relay.stdout else ""
        if not line.startswith("relay ready"):
            rest = self._relay.stdout.read() if self._relay.stdout else ""
            raise NetnsUnavailableError(f"the delay relay did not start: {line}{rest}".strip())

    def _wait_link(self, timeout: float = 5.0) -> None:
        """Until a datagram crosses the link both ways (the veths are up, ARP answered)."""
        probe = [sys.executable, "-c", _PROBE, ROBOT_IP, CONTROL_IP]
        end = time.monotonic() + timeout
        last = ""
        while time.monotonic() < end:
            server = subprocess.Popen(["ip", "netns", "exec", self.control, *probe, "serve"],
                                      stdout=subprocess.PIPE, text=True)
            try:
                ready = server.stdout.readline() if server.stdout else ""
                if ready.strip() == "serving":
                    c = subprocess.run(["ip", "netns", "exec", self.robot, *probe, "ping"],
                                       capture_output=True, text=True, timeout=5)
                    last = (c.stdout + c.stderr).strip()
                    if c.returncode == 0:
                        return
            finally:
                server.kill()
                server.wait()
            time.sleep(0.1)
        raise NetnsUnavailableError(f"no datagram crossed the test link in {timeout} s: {last}")

    # -- use -----------------------------------------------------------------------------------
    def exec(self, ns: str, cmd: list[str], check: bool = True
             ) -> subprocess.CompletedProcess:
        r = subprocess.run(["ip", "netns", "exec", ns, *cmd], capture_output=True, text=True,
                           timeout=30)
        if check and r.returncode != 0:
            raise NetnsUnavailableError(f"in {ns}: `{' '.join(cmd)}`: "
                                   f"{(r.stderr or r.stdout).strip() or r.returncode}")
        return r

    def popen(self, ns: str, cmd: list[str], env: dict[str, str], out: Path
              ) -> subprocess.Popen:
        """`cmd` in namespace `ns` (a process group of its own), its output to `out`."""
        with open(out, "wb") as f:
            return subprocess.Popen(["ip", "netns", "exec", ns, *cmd], env=env, stdout=f,
                                    stderr=subprocess.STDOUT, start_new_session=True)

    def inode(self, ns: str) -> int:
        return os.stat(NETNS_DIR / ns).st_ino

    # -- clean-up ------------------------------------------------------------------------------
    def close(self) -> None:
        """End the relay, delete every namespace made (their veth ends go with them) and any
        veth still in the root namespace. Safe to call twice, and after a failed create."""
        if self._relay is not None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self._relay.pid, signal.SIGTERM)
            try:
                self._relay.wait(5)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self._relay.pid, signal.SIGKILL)
                self._relay.wait()
            if self._relay.stdout:
                self._relay.stdout.close()
            self._relay = None
        for dev in self._root_links:
            _ip("link", "del", dev, check=False)
        self._root_links.clear()
        for ns in reversed(self._made):
            kill_inside(ns)
            _ip("netns", "del", ns, check=False)
        self._made.clear()

    def leftovers(self) -> list[str]:
        """Namespaces and links of this instance that still exist (empty after close)."""
        names = [n for n in (self.robot, self.control, self.link or "") if n]
        out = [n for n in names if (NETNS_DIR / n).exists()]
        links = _ip("-o", "link", "show", check=False).stdout
        out += [w for w in re.findall(r"^\d+: ([^:@]+)", links, re.M)
                if w.startswith(f"k{self.tag}")]
        return out


def netem_available() -> bool:
    """Whether the kernel has sch_netem: a netem qdisc on the loopback of a throwaway
    namespace (nothing else touched)."""
    if shutil.which("tc") is None:
        return False
    ns = f"{PREFIX}{os.getpid()}probe"
    if _ip("netns", "add", ns, check=False).returncode != 0:
        return False
    try:
        r = subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", "lo",
                            "root", "netem", "delay", "1ms"], capture_output=True, text=True,
                           timeout=10)
        return r.returncode == 0
    finally:
        _ip("netns", "del", ns, check=False)


# A datagram to the control host and back (what _wait_link sends): "serve" answers one.
_PROBE = """
import socket, sys
robot, control, what = sys.argv[1:4]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
if what == "serve":
    s.bind((control, 47999)); print("serving", flush=True)
    s.settimeout(10); data, addr = s.recvfrom(64); s.sendto(data, addr)
else:
    s.bind((robot, 0)); s.settimeout(1.0)
    s.sendto(b"ping", (control, 47999)); assert s.recvfrom(64)[0] == b"ping"
"""


# -- the userspace netem (runs inside the link namespace) ------------------------------------
def relay(dev_a: str, dev_b: str, delay_s: float) -> None:
    """Copy every frame that arrives on `dev_a` out of `dev_b` and back, `delay_s` after it
    arrived, in arrival order (a FIFO per direction, as netem's constant delay keeps); until
    SIGTERM, or the process that started it is gone (then nobody would end it)."""
    socks = []
    for dev in (dev_a, dev_b):
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        s.setsockopt(SOL_PACKET, PACKET_VNET_HDR, 1)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        s.bind((dev, 0))
        s.setblocking(False)
        socks.append(s)
    with contextlib.suppress(OSError):  # the delay's precision on a busy machine
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    due: list[tuple[float, int, int, bytes]] = []  # (time, seq, out index, frame)
    seq = 0
    parent = os.getppid()
    print("relay ready", flush=True)
    fds = {s.fileno(): i for i, s in enumerate(socks)}
    while os.getppid() == parent:
        now = time.monotonic()
        timeout = max(0.0, due[0][0] - now) if due else 0.5
        ready, _, _ = select.select(socks, [], [], timeout)
        now = time.monotonic()
        for s in ready:
            i = fds[s.fileno()]
            while True:
                try:
                    frame, addr = s.recvfrom(VNET_HDR_LEN + 65536)
                except BlockingIOError:
                    break
                if addr[2] == socket.PACKET_OUTGOING:  # our own copy out of this end
                    continue
                heapq.heappush(due, (now + delay_s, seq, 1 - i, frame))
                seq += 1
        now = time.monotonic()
        while due and due[0][0] <= now:
            _, _, out, frame = heapq.heappop(due)
            with contextlib.suppress(OSError):  # a full queue drops, as a link would
                socks[out].send(frame)


def _relay_main(argv: list[str]) -> int:
    dev_a, dev_b, delay_ms = argv[0], argv[1], float(argv[2])
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        relay(dev_a, dev_b, delay_ms / 1000.0)
    except OSError as exc:
        print(f"relay failed: {exc}", flush=True)
        return 1
    return 0


if __name__ == "__main__":
    if len(sys.argv) >= 5 and sys.argv[1] == "relay":
        sys.exit(_relay_main(sys.argv[2:]))
    print(__doc__)
    sys.exit(2)

