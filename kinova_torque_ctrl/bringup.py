"""`ktc bringup`: the graph's nodes as separate processes (what `launch/sim.launch.py` does on
a full Jazzy install), stopped together.

Each node runs as `python -m kinova_torque_ctrl.nodes.<name> --ros-args --params-file
<config> --params-file <overrides>` in a process group of its own; the overrides file holds
`use_sim_time: true` and the command line's choices under each node's own section (a `-p`
on the command line would lose against the node's section of the config file). When one
process exits, or on Ctrl-C, all are stopped: SIGINT, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .config import ConfigError, deep_merge, default_config_path, load_setup
from .nodes import EXECUTORS
from .paths import bags_dir
from .process_status import describe_exit
from .sim.plant_config import PlantConfig

NODES = ("recorder", "inner_loop", "task_qp", "sim_bridge")  # start order
STOP_ORDER = ("sim_bridge", "task_qp", "inner_loop", "recorder")


def ros_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment every node gets: loopback only, a domain, the wheels' ament index."""
    out = dict(os.environ if env is None else env)
    out.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out.setdefault("ROS_DOMAIN_ID", "42")
    out.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    prefixes = [p for p in out.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        out["AMENT_PREFIX_PATH"] = os.pathsep.join([sys.prefix, *prefixes])
    out["PYTHONUNBUFFERED"] = "1"
    return out


@dataclass
class GraphOptions:
    config: Path | None = None
    compensator: str | None = None
    payload: float | None = None
    duration: float | None = None
    stepping: str = "lockstep"
    record: bool = False
    bag_dir: Path | None = None
    bag_name: str | None = None
    params: dict[str, dict[str, Any]] = field(default_factory=dict)  # {node: nested}
    executor: str | None = None
    composed: bool = False
    log_dir: Path | None = None  # each node's output to <log_dir>/<node>.log

    def overrides(self) -> dict[str, dict[str, Any]]:
        over: dict[str, dict[str, Any]] = {n: {"use_sim_time": True} for n in NODES}
        # One stepping for the graph: the bridge steps so, the inner loop pairs so.
        over["sim_bridge"]["stepping"] = self.stepping
        over["inner_loop"]["stepping"] = self.stepping
        if self.compensator is not None:
            over["inner_loop"]["compensator"] = self.compensator
        if self.payload is not None:
            over["sim_bridge"]["plant"] = {"payload": {"mass": float(self.payload)}}
        if self.duration is not None:
            over["sim_bridge"]["duration"] = float(self.duration)
        # The first state waits for the other nodes (task_qp, inner_loop, the recorder).
        over["sim_bridge"]["wait_for_subscribers"] = 3 if self.record else 2
        over["sim_bridge"]["start_delay"] = 0.5 if self.record else 0.0
        for node, p in self.params.items():
            over[node] = deep_merge(over.get(node, {}), p)
        return over


class Graph:
    """The running processes of one graph."""

    def __init__(self, options: GraphOptions, env: Mapping[str, str] | None = None,
                 log=print) -> None:
        self.options = options
        self.env = ros_env(env)
        self.log = log
        self.config = Path(options.config) if options.config else default_config_path()
        over = options.overrides()
        # Refuse a bad configuration before anything starts.
        if options.payload is not None and not options.payload >= 0:
            raise ConfigError(f"--payload: must be >= 0 kg, got {options.payload}")
        setup = load_setup(self.config, {k: v for k, v in over.items() if k != "recorder"})
        PlantConfig.from_dict(setup.plant, source=setup.source)
        self.setup = setup
        self.workdir = Path(options.log_dir) if options.log_dir else Path(
            tempfile.mkdtemp(prefix="ktc_bringup_"))
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.bag: Path | None = None
        if options.record:
            name = options.bag_name or f"graph_{setup.inner_loop.compensator}"
            directory = Path(options.bag_dir) if options.bag_dir else bags_dir()
            self.bag = directory / f"{name}_{time.strftime('%Y%m%d_%H%M%S')}.mcap"
            i = 1
            while self.bag.exists():
                self.bag = directory / f"{name}_{time.strftime('%Y%m%d_%H%M%S')}_{i}.mcap"
                i += 1
            over["recorder"]["path"] = str(self.bag.resolve())
        self.overrides_file = self.workdir / "overrides.yaml"
        self.overrides_file.write_text(yaml.safe_dump(
            {n: {"ros__parameters": p} for n, p in over.items()}, sort_keys=False))
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, Any] = {}

    @property
    def names(self) -> list[str]:
        if self.options.composed:
            return ["composed"]
        return [n for n in NODES if n != "recorder" or self.options.record]

    def command(self, name: str) -> list[str]:
        cmd = [sys.executable, "-m", f"kinova_torque_ctrl.nodes.{name}"]
        if name == "composed" and self.options.record:
            cmd.append("--record")
        if self.options.executor:
            cmd += ["--executor", self.options.executor]
        return [*cmd, "--ros-args", "--params-file", str(self.config),
                "--params-file", str(self.overrides_file)]

    def log_path(self, name: str) -> Path:
        return self.workdir / f"{name}.log"

    # -- processes -----------------------------------------------------------------------------
    def start(self) -> None:
        for name in self.names:
            self.start_node(name)

    def start_node(self, name: str) -> subprocess.Popen:
        out = None
        if self.options.log_dir is not None:
            out = open(self.log_path(name), "ab")  # closed in stop()
            self._logs[name] = out
        proc = subprocess.Popen(self.command(name), env=self.env, stdout=out,
                                stderr=subprocess.STDOUT if out else None,
                                start_new_session=True)
        self.procs[name] = proc
        return proc

    def signal(self, name: str, sig: int) -> None:
        proc = self.procs[name]
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass

    def exited(self) -> tuple[str, int] | None:
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None:
                return name, code
        return None

    def wait(self, timeout: float | None = None) -> tuple[str, int] | None:
        """Until one process exits (its name and exit code) or `timeout` s (None)."""
        end = None if timeout is None else time.monotonic() + timeout
        while end is None or time.monotonic() < end:
            done = self.exited()
            if done is not None:
                return done
            time.sleep(0.05)
        return None

    def stop(self, timeout: float = 5.0) -> dict[str, int]:
        """SIGINT each (the bridge first, the recorder last), then SIGTERM, then SIGKILL."""
        order = [n for n in STOP_ORDER if n in self.procs] + [
            n for n in self.procs if n not in STOP_ORDER]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            for name in order:
                self.signal(name, sig)
                try:
                    self.procs[name].wait(timeout)
                except subprocess.TimeoutExpired:
                    self.log(f"{name} did not stop on {sig.name}")
            if all(p.poll() is not None for p in self.procs.values()):
                break
        for f in self._logs.values():
            f.close()
        self._logs.clear()
        return {n: p.returncode for n, p in self.procs.items()}

    def run(self) -> int:
        """Start, wait for Ctrl-C or the first exit, stop all. The first exit's code."""
        def on_term(signum, frame):
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, on_term)
        code = 0
        try:
            self.start()
            first = self.wait()
            if first is not None:
                name, code = first
                self.log(f"{name} stopped ({describe_exit(code)}): stopping the graph")
        except KeyboardInterrupt:
            self.log("Ctrl-C: stopping the graph")
        finally:
            codes = self.stop()
            signal.signal(signal.SIGTERM, previous)
        bad = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT)}
        for n, c in bad.items():
            self.log(f"{n}: {describe_exit(c)}")
        if self.bag is not None:
            self.log(f"bag: {self.bag}")
        return code if code > 0 else (1 if bad else 0)


def bringup_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ktc bringup",
                                description="start the graph (sim bridge, task QP, inner loop)")
    p.add_argument("--config", type=Path, default=None, help="params file")
    p.add_argument("--compensator", choices=("ID", "PF", "ET"))
    p.add_argument("--payload", type=float, metavar="KG")
    step = p.add_mutually_exclusive_group()
    step.add_argument("--lockstep", dest="stepping", action="store_const", const="lockstep")
    step.add_argument("--realtime", dest="stepping", action="store_const", const="realtime")
    p.add_argument("--duration", type=float, metavar="S", help="s of sim time (0: forever)")
    p.add_argument("--record", action="store_true", help="record to bags/")
    p.add_argument("--bag-dir", type=Path)
    p.add_argument("--name", help="bag name prefix")
    p.add_argument("--executor", choices=EXECUTORS,
                   help=f"spin path of every node (default {EXECUTORS[0]})")
    p.add_argument("--composed", action="store_true",
                   help="all nodes in one process, on one executor")
    p.add_argument("--log-dir", type=Path, help="each node's output to LOG_DIR/<node>.log")
    return p


def bringup_main(argv: list[str] | None = None) -> int:
    a = bringup_parser().parse_args(argv)
    opts = GraphOptions(config=a.config, compensator=a.compensator, payload=a.payload,
                        duration=a.duration, stepping=a.stepping or "lockstep",
                        record=a.record, bag_dir=a.bag_dir, bag_name=a.name,
                        executor=a.executor, composed=a.composed, log_dir=a.log_dir)
    try:
        graph = Graph(opts)
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return graph.run()
