"""The `ktc` subcommands that talk to a running graph (wired into cli.py):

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

from .bringup import bringup_main
from .param_client import ParamError, get_parameter, set_parameter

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
        print(f"error: {exc}", file=sys.stderr)
        return 2


def param_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="ktc param", description="get/set a node's parameter")
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("get")
    g.add_argument("node")
    g.add_argument("name")
    s = sub.add_parser("set")
    s.add_argument("node")
    s.add_argument("name")
    s.add_argument("value", help="YAML: ET, 20.0, [1, 2, 3]")
    for q in (g, s):
        q.add_argument("--timeout", type=float, default=5.0)
    a = p.parse_args(argv)
    try:
        if a.cmd == "get":
            print(get_parameter(a.node, a.name, a.timeout))
            return 0
        return _report(set_parameter(a.node, a.name, yaml.safe_load(a.value), a.timeout))
    except ParamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
