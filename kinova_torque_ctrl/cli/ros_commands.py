"""The `ktc` subcommands that talk to a running graph (wired into cli/main.py):

    ktc bringup [--compensator X] [--payload KG] [--lockstep|--realtime] [--duration S]
                [--record] [--composed]
    ktc switch ET                               # = ros2 param set /inner_loop compensator ET
    ktc param get inner_loop pf.k_mass
    ktc param set inner_loop et.lambda "[10, 10, 10, 10, 10, 10, 10]"

Values are read as YAML, like `ros2 param set` does.
"""

from __future__ import annotations

import argparse
import sys

import yaml

from ..apps.bringup import bringup_main
from ..apps.param_client import ParamError, get_parameter, set_parameter
from ..core.params_yaml import loads_yaml

__all__ = ["bringup_main", "param_main", "switch_main"]


def _report(result) -> int:
    if result.successful:
        print("Set parameter successful")
        return 0
    print(f"Setting parameter failed: {result.reason}", file=sys.stderr)
    return 1


def switch_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="ktc switch",
                                description="switch the running inner loop's compensator")
    p.add_argument("compensator", help="ID, PF or ET")
    p.add_argument("--node", default="inner_loop")
    p.add_argument("--timeout", type=float, default=5.0)
    a = p.parse_args(argv)
    try:
        return _report(set_parameter(a.node, "compensator", a.compensator, a.timeout))
    except ParamError as exc:
        print(f"ktc: error: {exc}", file=sys.stderr)
        return 2


PARAM_NODES = ("inner_loop", "task_qp", "sim_bridge", "recorder", "kortex_bridge")


def list_parameters(node: str | None) -> int:
    """`ktc param list [NODE]`: name, default, constraints, whether it may change while
    running, and the description: what `ros2 param describe` tells of a running node."""
    from ..nodes import common
    from ..nodes.kortex_bridge import kortex_bridge_specs

    tables = {"inner_loop": common.inner_loop_specs, "task_qp": common.task_qp_specs,
              "sim_bridge": common.sim_bridge_specs, "recorder": common.recorder_specs,
              "kortex_bridge": kortex_bridge_specs}
    for name in [node] if node else PARAM_NODES:
        print(f"{name}:")
        for spec in tables[name]():
            when = "run time" if spec.dynamic else "start"
            limits = f" [{spec.constraints}]" if spec.constraints else ""
            print(f"  {spec.name} = {spec.default!r}{limits} ({when}): {spec.description}")
    return 0


def param_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="ktc param", description="get/set a node's parameter")
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("get")
    g.add_argument("node")
    g.add_argument("name")
    ls = sub.add_parser("list", help="every parameter of a node, as its config class "
                                     "describes it (no graph needed)")
    ls.add_argument("node", nargs="?", choices=PARAM_NODES)
    s = sub.add_parser("set")
    s.add_argument("node")
    s.add_argument("name")
    s.add_argument("value", help="YAML: ET, 20.0, [1, 2, 3]")
    for q in (g, s):
        q.add_argument("--timeout", type=float, default=5.0)
    a = p.parse_args(argv)
    if a.cmd == "list":
        return list_parameters(a.node)
    try:
        if a.cmd == "get":
            print(get_parameter(a.node, a.name, a.timeout))
            return 0
        try:
            value = loads_yaml(a.value)  # as `ros2 param set` reads it (rcl's YAML types)
        except yaml.YAMLError as exc:
            print(f"ktc: error: {a.name}: not a YAML value: {a.value!r} ({exc})",
                  file=sys.stderr)
            return 2
        return _report(set_parameter(a.node, a.name, value, a.timeout))
    except ParamError as exc:
        print(f"ktc: error: {exc}", file=sys.stderr)
        return 2
