"""The graph's one description: what each node of a `ktc bringup` or a launch file
(launch/*.launch.py, through `launch_plan`) starts with, checked before any node starts
(`plan_graph`: the nodes, their params files, the choices of the command line under each
node's own section).

`--kortex` starts `kortex_bridge` (the Gen3 through Kortex; `--emulated`: its MuJoCo
emulation) in place of `sim_bridge`, with the same task QP, inner loop and recorder. It gets
the sim bridge's plant (payload included) for its emulation (and its `dead_graph_timeout`
if the params set one), the graph's stepping (lockstep,
emulated only: the cyclic process steps the plant once the command answering its state
came, stamps and /clock in emulation time, so the rest of the graph runs on sim time; in
real time the stamps are the wall clock and no node uses sim time) and `--duration`; the
real arm also gets config/gen3_kortex.yaml (its address, limits) and runs in real time only.

`--only NODE...` starts only those nodes of the same plan (a graph across hosts: each host
runs `ktc bringup` with the same options and its own `--only`, e.g. the bridge on the robot
PC and the task QP, the inner loop and the recorder on another; README, "Bridge and
controllers on two hosts"). The overrides are the whole graph's, so the bridge still waits
for the recorder on the other host; a bag is named only where the recorder runs.

`--namespace NS` runs the graph in a ROS namespace (two arms in one domain, README "Two
arms"): every node gets `-r __ns:=NS` and the remap rule `/clock:=clock` (each arm's
simulation its own NS/clock: `messages.CLOCK_REMAP`), and the params files with their node
sections qualified by NS (`GraphPlan.params_files`: rcl gives a bare `inner_loop:` section
to /inner_loop only). One graph per namespace of a domain: `domain_claim`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...apps.config import load_setup
from ...bag import check_bag_name
from ...core.fields import ConfigError
from ...core.params_file import deep_merge, default_config_path
from ...core.params_yaml import dumps_yaml, read_mapping
from ...core.paths import PACKAGE, config_file
from ...interfaces import messages as m
from ...interfaces.messages import check_namespace
from ...sim.plant_config import PlantConfig

NODES = ("recorder", "inner_loop", "task_qp", "sim_bridge")  # start order
#: --single-loop: the task QP and the inner loop run in the bridge's process (the sim's:
#: `nodes.single_loop`; the Kortex bridge's: in its cyclic process, the two nodes its ROS
#: faces); the recorder stays a process of its own.
SINGLE_LOOP_NODES = ("recorder", "sim_bridge")
KORTEX_SINGLE_LOOP_NODES = ("recorder", "kortex_bridge")
KORTEX_NODES = ("recorder", "inner_loop", "task_qp", "kortex_bridge")  # --kortex
#: The graph's node names: a node of that name in the domain is a second graph.
GRAPH_NODE_NAMES = ("sim_bridge", "kortex_bridge", "task_qp", "inner_loop", "recorder")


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
    single_loop: bool = False  # the task QP and the inner loop in the bridge's cycle
    log_dir: Path | None = None  # each node's output to <log_dir>/<node>.log
    domain: int | None = None  # the ROS domain (None: ROS_DOMAIN_ID, or a free one)
    force_domain: bool = False  # start beside another bringup holding the given domain
    kortex: bool = False  # kortex_bridge in place of sim_bridge
    emulated: bool = False  # ... on the emulated arm
    namespace: str = ""  # the graph's ROS namespace ("" the root, "/arm1"; check() makes it so)
    #: Start only these nodes of the graph (the rest run elsewhere: a graph across hosts,
    #: each host given the same options and its own part); None: all of them.
    only: tuple[str, ...] | None = None

    @property
    def bridge(self) -> str:
        return "kortex_bridge" if self.kortex else "sim_bridge"

    @property
    def nodes(self) -> tuple[str, ...]:
        """The graph's processes, by the node each runs (start order)."""
        if self.single_loop:
            return KORTEX_SINGLE_LOOP_NODES if self.kortex else SINGLE_LOOP_NODES
        return KORTEX_NODES if self.kortex else NODES

    def check(self) -> None:
        """ConfigError on a combination that cannot run."""
        try:
            self.namespace = check_namespace(self.namespace, "--namespace")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if self.emulated and not self.kortex:
            raise ConfigError("--emulated: the emulated Kortex arm needs --kortex")
        if self.single_loop and self.composed:
            raise ConfigError("--single-loop: not with --composed (the single loop is the "
                              "bridge's process already)")
        if self.kortex and self.composed:
            raise ConfigError("--composed: not with --kortex (its cyclic process is a "
                              "process of its own)")
        if self.only is not None:
            unknown = [n for n in self.only if n not in self.nodes]
            if unknown or not self.only:
                raise ConfigError(f"--only: {', '.join(unknown) or 'no node'}: the nodes of "
                                  f"this graph are {', '.join(self.nodes)}")
            if self.composed:
                raise ConfigError("--only: not with --composed (one process for all nodes)")
            if "recorder" in self.only and not self.record:
                raise ConfigError("--only recorder: needs --record")
        if self.kortex and not self.emulated and self.stepping == "lockstep":
            raise ConfigError("--kortex: the real arm sets the pace: add --realtime (or "
                              "--emulated for the MuJoCo-emulated arm, which can step in "
                              "lockstep)")

    def overrides(self) -> dict[str, dict[str, Any]]:
        over: dict[str, dict[str, Any]] = {n: {"use_sim_time": True} for n in NODES}
        if self.kortex and self.stepping != "lockstep":
            # Real time: the stamps are the wall clock, and nobody publishes /clock.
            over = {n: {"use_sim_time": False} for n in NODES}
        # One stepping for the graph: the bridge steps so, the inner loop pairs so.
        over["sim_bridge"]["stepping"] = self.stepping
        over["inner_loop"]["stepping"] = self.stepping
        if self.compensator is not None:
            over["inner_loop"]["compensator"] = self.compensator
        if self.payload is not None:
            over["sim_bridge"]["plant"] = {"payload": {"mass": float(self.payload)}}
        if self.duration is not None:
            over["sim_bridge"]["duration"] = float(self.duration)
        # The first state waits for the other nodes (task_qp, inner_loop, the recorder;
        # the single loop's two are in the bridge's process, taking no /joint_states).
        over["sim_bridge"]["wait_for_subscribers"] = (int(self.record) if self.single_loop
                                                      else 3 if self.record else 2)
        if self.single_loop:
            over["sim_bridge"]["single_loop"] = True
        over["sim_bridge"]["start_delay"] = 0.5 if self.record else 0.0
        if self.kortex:
            # The plant (the sim bridge's, payload included) is filled in by Graph.
            over["kortex_bridge"] = {
                "stepping": self.stepping, "emulated": self.emulated,
                "wait_for_subscribers": over["sim_bridge"]["wait_for_subscribers"],
                "start_delay": over["sim_bridge"]["start_delay"],
                "single_loop": self.single_loop}
            if self.duration is not None:
                over["kortex_bridge"]["duration"] = float(self.duration)
        for node, p in self.params.items():
            over[node] = deep_merge(over.get(node, {}), p)
        return over


#: The arguments of the launch files (launch/*.launch.py) and the GraphOptions field each
#: sets: the launch files and `ktc bringup` take them through the one `plan_graph`.
LAUNCH_ARGUMENTS = {
    "sim.launch.py": ("compensator", "payload", "stepping", "duration", "record", "config",
                      "namespace", "single_loop"),
    "kortex.launch.py": ("compensator", "payload", "duration", "record", "emulated", "ip",
                         "config", "namespace", "single_loop"),
}


def launch_namespace(argument: str, pushed: str | None = None) -> str:
    """A launch file's `namespace` argument under the namespace pushed around it
    (PushRosNamespace: the `ros_namespace` launch configuration), absolute as launch_ros
    makes it; `plan_graph` checks it."""
    argument = argument.strip()
    return argument if argument.startswith("/") else f"{(pushed or '').rstrip('/')}/{argument}"


def launch_plan(launch_file: str, arguments: Mapping[str, str]) -> GraphPlan:
    """The plan of a launch file's arguments (`context.launch_configurations`, strings, the
    ones LAUNCH_ARGUMENTS lists for it), as `ktc bringup` makes it from its command line: a
    value the nodes would refuse raises ConfigError before any node starts."""
    arg = {k: str(arguments[k]).strip() for k in LAUNCH_ARGUMENTS[launch_file]}

    def flag(name: str) -> bool:
        if arg[name].lower() not in ("true", "false"):
            raise ConfigError(f"{name}:={arg[name]}: true or false")
        return arg[name].lower() == "true"

    def number(name: str, unit: str) -> float:
        try:
            return float(arg[name])
        except ValueError:
            raise ConfigError(f"{name}:={arg[name]}: a number, in {unit}") from None

    common: dict[str, Any] = dict(
        compensator=arg["compensator"], payload=number("payload", "kg"),
        duration=number("duration", "s"), record=flag("record"),
        namespace=launch_namespace(arg["namespace"], arguments.get("ros_namespace")),
        config=Path(arg["config"]).expanduser() if arg["config"] else None)
    if "ip" in arg:  # the arm's launch file: real time, the bridge to the arm
        emulated = flag("emulated")
        return plan_graph(GraphOptions(
            **common, stepping="realtime", kortex=True, emulated=emulated,
            single_loop=flag("single_loop"),
            bag_name=f"{'emulated' if emulated else 'gen3'}_{arg['compensator']}",
            params={"kortex_bridge": {"ip": arg["ip"]}}))
    return plan_graph(GraphOptions(**common, stepping=arg["stepping"],
                                   single_loop=flag("single_loop")))


#: The nodes the arm's params file (config/gen3_kortex.yaml) is for, on the real arm: the
#: bridge (address, limits) and the control nodes (real-time stepping, FIFO priorities).
KORTEX_FILE_NODES = ("kortex_bridge", "task_qp", "inner_loop")


@dataclass(frozen=True)
class GraphPlan:
    """What each node of a graph starts with, for `ktc bringup` and the launch files alike:
    the nodes (start order), each node's params files in order, and the choices of the
    command line (or the launch arguments) under each node's own section, for a params file
    passed after them (a node's section wins over `/**`, and a later file's over an
    earlier's: so they take effect, which a `-p` or a launch_ros dict, both `/**`, do not
    against the config's sections)."""

    config: Path
    nodes: tuple[str, ...]
    files: dict[str, tuple[Path, ...]]
    overrides: dict[str, dict[str, Any]]
    setup: Any  # apps.config.SetupConfig, as the nodes will merge it
    namespace: str = ""  # every node's ("" the root, "/arm1")

    def section(self, node: str) -> str:
        """The params-file section node `node` reads: its name, qualified by the namespace
        (rcl matches a bare `inner_loop:` to /inner_loop only)."""
        return f"{self.namespace}/{node}" if self.namespace else node

    @property
    def remaps(self) -> tuple[tuple[str, str], ...]:
        """Every node's remap rules: a namespaced graph has a clock of its own."""
        return (m.CLOCK_REMAP,) if self.namespace else ()

    def ros_args(self) -> list[str]:
        """The namespace and the remaps, as `--ros-args` arguments."""
        out = ["-r", f"__ns:={self.namespace}"] if self.namespace else []
        for a, b in self.remaps:
            out += ["-r", f"{a}:={b}"]
        return out

    def overrides_yaml(self) -> str:
        return dumps_yaml({self.section(n): {"ros__parameters": p}
                           for n, p in self.overrides.items()})

    def params_files(self, directory: Path) -> dict[Path, Path]:
        """{config file: the file the nodes get}: the files themselves at the root; in a
        namespace, copies written to `directory` with each bare node section qualified
        (`inner_loop:` -> `/arm1/inner_loop:`; `/**` and qualified ones as they are)."""
        out: dict[Path, Path] = {}
        for f in dict.fromkeys(f for fs in self.files.values() for f in (*fs, self.config)):
            if not self.namespace:
                out[f] = f
                continue
            doc = read_mapping(Path(f), "config file", "a params file", ConfigError)
            doc = {k if str(k).startswith("/") else self.section(str(k)): v
                   for k, v in doc.items()}
            out[f] = Path(directory) / f"{Path(f).stem}{self.namespace.replace('/', '.')}.yaml"
            out[f].write_text(dumps_yaml(doc))
        return out

    def launch_nodes(self, directory: Path) -> list[tuple[str, dict[str, Any]]]:
        """[(node, launch_ros `Node` arguments)] for the launch files: each node in the
        plan's namespace with its remaps, its params files (namespaced copies written to
        `directory`) and then the overrides, written there too and passed last."""
        overrides = Path(directory) / "overrides.yaml"
        overrides.write_text(self.overrides_yaml())
        files = self.params_files(Path(directory))
        return [(n, dict(package=PACKAGE, executable=n, name=n,
                         namespace=self.namespace or None, remappings=list(self.remaps),
                         parameters=[*(str(files[f]) for f in self.files[n]), str(overrides)]))
                for n in self.nodes]


def plan_graph(options: GraphOptions) -> GraphPlan:
    """The nodes, files and per-node overrides of `options`, checked (ConfigError on a
    choice the nodes would refuse) before anything starts."""
    config = Path(options.config) if options.config else default_config_path()
    options.check()
    over = options.overrides()
    if options.payload is not None and not options.payload >= 0:
        raise ConfigError(f"--payload: must be >= 0 kg, got {options.payload}")
    setup = load_setup(config, {k: v for k, v in over.items()
                                if k not in ("recorder", "kortex_bridge")})
    PlantConfig.from_dict(setup.plant, source=setup.source)
    if options.kortex:
        # The emulation's plant is the sim bridge's (payload included), unless the command
        # line's params say otherwise.
        over["kortex_bridge"]["plant"] = deep_merge(
            dict(setup.plant), options.params.get("kortex_bridge", {}).get("plant", {}))
        PlantConfig.from_dict(over["kortex_bridge"]["plant"], source="kortex_bridge")
        if "dead_graph_timeout" in setup.bridge:  # lockstep's patience, as the sim's
            over["kortex_bridge"].setdefault("dead_graph_timeout",
                                             setup.bridge["dead_graph_timeout"])
    if options.record:
        over["recorder"].setdefault(
            "name", check_bag_name(options.bag_name or f"graph_{setup.inner_loop.compensator}"))
    nodes = tuple(n for n in options.nodes if (n != "recorder" or options.record)
                  and (options.only is None or n in options.only))
    arm = config_file("gen3_kortex.yaml")
    real_arm = options.kortex and not options.emulated
    files: dict[str, tuple[Path, ...]] = {
        n: (config, arm) if real_arm and n in KORTEX_FILE_NODES else (config,) for n in nodes}
    return GraphPlan(config, nodes, files, over, setup, options.namespace)

