"""docs/parameters.md, generated from the config classes: every parameter each node declares.

Each parameter is described once, in its config class (`core.fields.param`: default, unit and
meaning, bounds, whether it may change while the node runs); the nodes declare their ROS
parameters from those fields (`nodes/common.py`'s `*_specs`, `nodes/kortex_bridge.py`'s
`kortex_bridge_specs`). A hand-written reference would drift from them, so the page is
written from the same `ParamSpec`s, the way generate_parameter_library keeps its docs: `ktc
param reference` (or `make params-doc`, or `python -m kinova_torque_ctrl.apps.param_reference`)
writes it, `--check` exits 1 when the committed page differs, and
test/config/test_param_reference.py fails then, and when the node lists here differ from
what the nodes declare.

No rclpy (a headless module, layer 7): the node lists are composed here from the config
classes in the nodes' order, and the test compares them with the nodes' own, spec by spec.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..bag.config import RecorderConfig
from ..control.config import InnerLoopConfig, ReferenceConfig, TaskConfig
from ..core.fields import ParamSpec, param_specs
from ..hardware.bridge_core import KortexBridgeConfig
from ..hardware.cyclic.config import KortexNodeParams
from ..hardware.kortex_api_arm import ConnectionConfig
from ..model.config import ModelConfig
from ..sim.config import SimBridgeConfig
from ..sim.plant_config import plant_param_specs
from ..system.config import GraphConfig, RealtimeConfig

#: The committed page, from the repository's root.
PAGE = Path("docs") / "parameters.md"


def default_page() -> Path:
    """The checkout's page (a source or editable install), else docs/parameters.md here."""
    checkout = Path(__file__).resolve().parents[2]
    return checkout / PAGE if (checkout / PAGE.parent).is_dir() else PAGE


def common_specs() -> list[ParamSpec]:
    """The `/**` section, every node's (as `nodes.common.common_specs`)."""
    return [*param_specs(GraphConfig), *param_specs(ModelConfig, "model."),
            *param_specs(RealtimeConfig)]


def kortex_bridge_specs() -> list[ParamSpec]:
    """As `nodes.kortex_bridge.kortex_bridge_specs`: `stepping` defaults to realtime there."""
    common = [dataclasses.replace(s, default="realtime") if s.name == "stepping" else s
              for s in common_specs()]
    return [*common, *param_specs(KortexNodeParams), *param_specs(ConnectionConfig),
            *param_specs(KortexBridgeConfig), *plant_param_specs()]


#: Every node of the package -> every parameter it declares, in its declaration order.
NODE_SPECS: dict[str, Callable[[], list[ParamSpec]]] = {
    "inner_loop": lambda: [*common_specs(), *param_specs(InnerLoopConfig)],
    "task_qp": lambda: [*common_specs(), *param_specs(TaskConfig, "task."),
                        *param_specs(ReferenceConfig, "reference.")],
    "sim_bridge": lambda: [*common_specs(), *param_specs(SimBridgeConfig), *plant_param_specs()],
    "recorder": lambda: [*common_specs(), *param_specs(RecorderConfig)],
    "kortex_bridge": kortex_bridge_specs,
}

#: What a node's section says before its table.
NODE_NOTES = {
    "inner_loop": "The inner torque loop: which compensator and its gains, the ages it "
                  "answers, what it publishes. Only this node has parameters that change "
                  "while it runs.",
    "task_qp": "The task QP (`task.*`: gains and limits) and the reference it tracks "
               "(`reference.*`: the circle of the paper's section V).",
    "sim_bridge": "The MuJoCo plant's bridge: its stepping, watchdog and run length; the "
                  "plant itself is `plant.*`, below.",
    "recorder": "The bag: where, what, how it is written.",
    "kortex_bridge": "The real arm's bridge (config/gen3_kortex.yaml sets these for the "
                     "arm): the connection, the limits and timeouts of torque control, "
                     "diagnostics. With `emulated` the arm is the MuJoCo plant, `plant.*` "
                     "below.",
}


def _number(x: Any) -> str:
    """A default as a params file would write it: doubles with their point (`20.0`: ROS
    refuses an integer for a double), booleans in YAML's words."""
    if isinstance(x, bool):
        return str(x).lower()
    return repr(x) if isinstance(x, float) else str(x)


def _bound(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e12 else f"{x:g}"


def default_text(spec: ParamSpec) -> str:
    v = spec.default
    if v is None:
        return "unset"
    if isinstance(v, list):
        if v and all(x == v[0] for x in v) and len(v) > 1:
            return f"{len(v)} × {_number(v[0])}"
        return "[" + ", ".join(_number(x) for x in v) + "]"
    if v == "":
        return '""'
    return _number(v)


def type_text(spec: ParamSpec) -> str:
    t = spec.ros_type + (f"[{spec.length}]" if spec.length else "")
    if spec.dynamic_typing:
        t += " (or double)" if spec.broadcast else ", dynamic typing"
    return t


def bounds_text(spec: ParamSpec) -> str:
    """The interval ROS enforces for a scalar, else the constraints the class checks."""
    r = spec.range
    if r is None:
        return spec.constraints
    lo = "−inf" if r.lo is None else _bound(r.lo)
    hi = "inf" if r.hi is None else _bound(r.hi)
    return f"{'(' if r.lo_open or r.lo is None else '['}{lo}, {hi}{')' if r.hi is None else ']'}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def table(specs: list[ParamSpec]) -> list[str]:
    lines = ["| name | type | default | bounds | run time | meaning (unit first) |",
             "|---|---|---|---|---|---|"]
    for s in specs:
        cells = [f"`{s.name}`", type_text(s), f"`{default_text(s)}`", bounds_text(s),
                 "yes" if s.dynamic else "no", s.description]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return lines


def render() -> str:
    """The page, as `ktc param reference` writes it."""
    common = common_specs()
    plant = plant_param_specs()
    out = [
        "# Parameter reference",
        "",
        "<!-- Generated by `ktc param reference --output docs/parameters.md` from the config",
        "     classes (kinova_torque_ctrl/apps/param_reference.py); do not edit by hand:",
        "     test/config/test_param_reference.py fails when this page differs. -->",
        "",
        "You want to know what a parameter of a node means, its unit, default and bounds, and "
        "whether you may change it while the node runs. Every node declares these as typed ROS "
        "parameters (`ros2 param describe /inner_loop pf.k_mass`, or without a graph "
        "`ktc param list inner_loop`); the params files are config/gen3_sim.yaml and, on the "
        "arm, config/gen3_kortex.yaml ([tuning.md](tuning.md) says how to change them).",
        "",
        "- **type**: the ROS type; `double_array[7]` takes 7 values or, in a params file, one "
        "for all; \"or double\": one value for all also while running.",
        "- **bounds**: the interval ROS enforces (a `(` end is open), or for arrays and "
        "strings the rule the node's callback checks; rules across fields (PF's and ET's "
        "gains against the rate) are the node's too.",
        "- **run time**: yes if `ros2 param set` may change it while the node runs; the others "
        "are read-only after start.",
        "",
        "## Every node (`/**`)",
        "",
        "Each node declares these too (the params file's `/**` section).",
        "",
        *table(common),
    ]
    for node, specs_of in NODE_SPECS.items():
        own = [s for s in specs_of() if s not in common and s not in plant]
        uses_plant = any(s in plant for s in specs_of())
        out += ["", f"## {node}", "", NODE_NOTES[node]
                + (" It declares every `plant.*` parameter too." if uses_plant else ""),
                "", *table(own)]
    out += ["", "## The plant (`plant.*`: sim_bridge, kortex_bridge emulated)", "",
            "The MuJoCo plant: what a real Gen3 has and the controller's model may leave out "
            "(friction, rotor inertia, a payload, loads, a wall, noise, delay; "
            "[results.md](results.md) says what each does to the results).", "",
            *table(plant), ""]
    return "\n".join(out)


GENERATED_MARK = "<!-- Generated by `ktc param reference"


def foreign(path: Path) -> bool:
    """Whether `path` holds something other than a page this command wrote (the mark in its
    first lines): that file is not replaced without --force."""
    if not path.exists():
        return False
    if not path.is_file():
        return True
    with path.open(errors="replace") as f:
        head = f.read(4096)
    return GENERATED_MARK not in head


def write(path: Path) -> bool:
    """Write the page; True if it changed."""
    text = render()
    old = path.read_text() if path.exists() else None
    if old != text:
        path.write_text(text)
    return old != text


def check(path: Path) -> str | None:
    """Why the page at `path` is not what the classes generate, or None if it is."""
    if not path.exists():
        return f"{path}: missing"
    if path.read_text() != render():
        return f"{path}: differs from what the config classes generate"
    return None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--output", "-o", type=Path, default=None, metavar="PATH",
                   help=f"write the page there (default: {PAGE} of the checkout; '-': stdout)")
    p.add_argument("--force", action="store_true",
                   help="replace PATH even if it is not a page this command wrote")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if the page differs from what the classes "
                        "generate")


def run(a: argparse.Namespace) -> int:
    path = a.output if a.output is not None else default_page()
    if str(path) == "-":
        sys.stdout.write(render())
        return 0
    if a.check:
        why = check(path)
        if why:
            print(f"ktc: error: {why}: run `ktc param reference --output {path}`",
                  file=sys.stderr)
            return 1
        print(f"{path}: up to date")
        return 0
    if foreign(path) and not a.force:
        print(f"ktc: error: {path}: exists and is not a parameter reference this command "
              f"wrote; nothing written (another path, or --force to replace it)",
              file=sys.stderr)
        return 2
    print(f"{path}: {'written' if write(path) else 'unchanged'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinova_torque_ctrl.apps.param_reference",
                                description="write docs/parameters.md from the config classes")
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
