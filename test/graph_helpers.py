"""Shared by the end-to-end graph tests: real node processes, real DDS, on loopback, each
test module in a DDS domain of its own (60-99)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import yaml

from kinova_torque_ctrl.bag import read_messages
from kinova_torque_ctrl.cli.bringup import supervisor
from kinova_torque_ctrl.cli.bringup.plan import GraphOptions
from kinova_torque_ctrl.cli.bringup.supervisor import Graph
from kinova_torque_ctrl.core.params_file import default_config_path
from kinova_torque_ctrl.interfaces import messages as m

# A shorter protocol than section V's, so that 2 s of sim time include a tracking phase:
# settle 0.1 s, approach 0.6 s, ramp 0.5 s, tracking from t = 1.2 s.
FAST_REFERENCE = {"settle_time": 0.1, "approach_time": 0.6, "ramp_time": 0.5}
TRACK_START = 1.2


def suite_slot() -> int:
    """This suite's slot on the host (0-7, claimed by conftest.py for the whole session, so
    that two suites never meet on a domain); a process that was not started under pytest
    falls back on its process id."""
    text = os.environ.get("KTC_TEST_SLOT", "")
    return int(text) % 8 if text.isdigit() else os.getpid() % 8


def module_domain(block: int) -> int:
    """A DDS domain for one test module: block k (0..27) owns domains 60+8k .. 67+8k (blocks
    21-27: 4+8(k-21) ...), and this suite's slot (`suite_slot`) picks one of the eight, so
    two suites running at once (CI and a developer, two clones) never share a domain.
    Blocks: 0 lockstep (and the single loop), 1 the switched run (conftest.py: the
    switch's and the bag metadata's), 2 watchdog, 3 params, 4 recorder, 5 stale, 6 lean
    executor,
    7-8 Kortex (7 the kortex node's tests, 8 the cyclic node's and the Kortex experiment's),
    9 crash, 10 real time, 11 hostile parameters and the DDS transport, 12 the recorder's
    safety and params YAML, 13 `ktc` as a user runs it (its errors, `ktc analyse`, the docs'
    shell blocks), 14 faults, 15 graph integrity (and its domain picking: the whole
    block), 16 bag metadata (its other tests), 17 launch, 18 effort controller QoS,
    19 replay, 7 parameter descriptors, 20 namespaces, 21 visualisation, 22 two hosts,
    23 progress, 24 node teardown, 25 the suite's default ROS_DOMAIN_ID (conftest.py),
    26 bringup's stop signals, 27 the soak (benchmarks/soak.py: a free one of its eight,
    52-59, `domain_claim.pick_domain`).
    Block 20 is the last above 60 whose domains (220-227) have RTPS ports (domain <= 232);
    blocks 21-27 take 4-59 (0-3 stay free: 0 is everyone's default)."""
    assert 0 <= block <= 27
    base = 60 + 8 * block if block <= 20 else 4 + 8 * (block - 21)
    return base + suite_slot()


def ros_env(domain: int, tmp: Path) -> dict[str, str]:
    """The package's node environment (`supervisor.ros_env`: the wheels' ament index, ...) in
    `domain`, loopback only whatever the caller's environment says, ROS logs under `tmp`."""
    env = supervisor.ros_env()
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_LOG_DIR"] = str(tmp / "ros_log")
    return env


def fast_config(tmp: Path, watchdog_timeout: float | None = None) -> Path:
    """The package's params file with the short protocol (and the default watchdog: in
    lockstep it counts unanswered steps, so a loaded machine cannot trip it)."""
    doc = yaml.safe_load(default_config_path().read_text())
    doc["task_qp"]["ros__parameters"]["reference"].update(FAST_REFERENCE)
    if watchdog_timeout is not None:
        doc["sim_bridge"]["ros__parameters"]["watchdog_timeout"] = watchdog_timeout
    path = tmp / "fast.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def fast_overrides(compensator: str | None = None) -> dict:
    over: dict = {"task_qp": {"reference": dict(FAST_REFERENCE)}}
    if compensator:
        over["inner_loop"] = {"compensator": compensator}
    return over


def make_graph(tmp: Path, domain: int, **options) -> Graph:
    if "config" not in options:  # not setdefault: fast_config() would rewrite a given file
        options["config"] = fast_config(tmp)
    options.setdefault("log_dir", tmp / "logs")
    options.setdefault("bag_dir", tmp / "bags")
    return Graph(GraphOptions(**options), env=ros_env(domain, tmp), log=print)


@contextmanager
def running_nodes(tmp: Path, domain: int, *names: str, **options) -> Iterator[Graph]:
    """A graph (make_graph) of which only the nodes `names` are started, in that order;
    stopped on leaving the block, however it ends."""
    graph = make_graph(tmp, domain, **options)
    try:
        for name in names:
            graph.start_node(name)
        yield graph
    finally:
        graph.stop()


@contextmanager
def live_inner_loop(tmp: Path, domain: int):
    """An inner_loop node alone in `domain` and a `ParamClient` it has answered (its
    compensator, PF): (client, graph); both closed on leaving the block."""
    from contextlib import closing

    from kinova_torque_ctrl.cli.param_client import ParamClient, ParamError

    with running_nodes(tmp, domain, "inner_loop") as graph, \
            closing(ParamClient(domain_id=domain)) as client:
        def up():
            try:
                return client.get("inner_loop", "compensator", timeout=1.0) == "PF"
            except ParamError:
                return False
        assert wait_for(up, 60), read_log(graph, "inner_loop")
        yield client, graph


@contextmanager
def ros_context(domain: int):
    """An rclpy context of the test process's own on `domain`; shut down on leaving the
    block, however it ends."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def run_graph(graph: Graph, timeout: float = 120.0) -> dict[str, int]:
    """Start, wait for the bridge to finish its duration, stop all; exit codes."""
    graph.start()
    try:
        first = graph.wait(timeout)
        assert first is not None, f"graph still running after {timeout} s"
        assert first == ("sim_bridge", 0), f"{first}: {read_log(graph, first[0])}"
    finally:
        codes = graph.stop()
    return codes


def read_log(graph: Graph, name: str) -> str:
    p = graph.log_path(name)
    return p.read_text(errors="replace") if p.exists() else ""


def wait_for(pred, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


def sim_clock(client) -> dict[str, int]:
    """{"t": ns}: the latest /clock the `ParamClient`'s node has taken (−1 before the first);
    it moves as that client's executor spins (`spin_until_sim_time`, `client.executor`)."""
    from rosgraph_msgs.msg import Clock

    from kinova_torque_ctrl.nodes.common import STREAM_QOS

    now = {"t": -1}

    def on_clock(msg) -> None:
        now["t"] = m.time_to_ns(msg.clock)

    client.node.create_subscription(Clock, m.CLOCK, on_clock, STREAM_QOS)
    return now


def spin_until_sim_time(client, now: dict[str, int], t_ns: float, timeout: float) -> bool:
    """Spin the client until `now` (`sim_clock`) passes `t_ns`; False after `timeout` s."""
    def reached() -> bool:
        client.executor.spin_once(timeout_sec=0.05)
        return now["t"] >= t_ns

    return wait_for(reached, timeout, step=0)


def stamped(bag: Path, topic: str, field) -> dict[int, np.ndarray]:
    """{stamp ns: field(message)} for one topic of a bag (the first message of a stamp)."""
    out: dict[int, np.ndarray] = {}
    for b in read_messages(bag, topics=[topic]):
        t = m.time_to_ns(b.message.header.stamp) if hasattr(b.message, "header") else \
            b.log_time_ns
        out.setdefault(t, np.asarray(field(b.message), dtype=float))
    return out


def position(msg) -> list[float]:
    p = msg.pose.position
    return [p.x, p.y, p.z]


# -- `ktc` as a user runs it, and the processes it starts -----------------------------------
def block_domains(block: int) -> list[int]:
    """Every domain of a module_domain block, this session's first."""
    first = module_domain(block)
    base = first - suite_slot()
    return [base + (first - base + k) % 8 for k in range(8)]


def ktc_env(tmp: Path, domain: int | None) -> dict[str, str]:
    """The environment of a `ktc` command: loopback; ROS_DOMAIN_ID only if `domain`."""
    env = ros_env(0, tmp)
    del env["ROS_DOMAIN_ID"]
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    # The user's settings, not the test process's (conftest made them SYSTEM_DEFAULT + file).
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    for k in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        env.pop(k, None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def ktc(args: list[str], env: dict[str, str], out: Path | None = None) -> subprocess.Popen:
    """`ktc ARGS` as a process of its own (its output to `out`, else captured)."""
    stdout = open(out, "wb") if out is not None else subprocess.PIPE
    return subprocess.Popen([sys.executable, "-m", "kinova_torque_ctrl.cli", *args], env=env,
                            stdout=stdout, stderr=subprocess.STDOUT, start_new_session=True)


def exited(pid: int) -> bool:
    """Whether process `pid` has ended (gone, or a zombie: exited, not yet reaped)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return "State:\tZ" in f.read()
    except FileNotFoundError:
        return True


def children(pid: int) -> dict[str, int]:
    """{node module name: pid} of the node processes `pid` started (`ktc bringup`)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rpartition(")")[2].split()[1])
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid and b"-m" in cmd:
            module = cmd[cmd.index(b"-m") + 1].decode()
            out[module.rpartition(".")[2]] = int(d.name)
    return out


def stop_process(proc: subprocess.Popen, timeout: float = 20.0) -> int:
    """SIGINT the process group, then SIGTERM, then SIGKILL; its exit code."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:  # not a session of its own
            proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            pass
    return proc.wait()
