"""`ktc bringup`'s command line: the options as a `plan.GraphOptions`, run by the
`supervisor` (the package's docstring says what a bringup does)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ...control.config import COMPENSATORS
from ...core.fields import ConfigError
from ...nodes import EXECUTORS
from .plan import GRAPH_NODE_NAMES, GraphOptions
from .supervisor import Graph


def bringup_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ktc bringup",
                                description="start the graph (sim bridge or kortex bridge, "
                                            "task QP, inner loop)")
    p.add_argument("--kortex", action="store_true",
                   help="kortex_bridge (the Gen3 through Kortex) in place of sim_bridge")
    p.add_argument("--emulated", action="store_true",
                   help="with --kortex: the MuJoCo-emulated arm, no robot")
    p.add_argument("--config", type=Path, default=None, help="params file")
    p.add_argument("--compensator", choices=COMPENSATORS)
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
    p.add_argument("--single-loop", action="store_true",
                   help="the task QP and the inner loop in the sim bridge's process, called "
                        "each cycle: every command in the cycle of its state")
    p.add_argument("--log-dir", type=Path, help="each node's output to LOG_DIR/<node>.log")
    p.add_argument("--only", nargs="+", metavar="NODE", choices=GRAPH_NODE_NAMES,
                   help="start only these nodes (a graph across hosts: the same options on "
                        "each host, each its own part)")
    p.add_argument("--namespace", default="", metavar="NS",
                   help="run the graph in ROS namespace NS (/arm1/joint_states, ...): two "
                        "arms in one domain, each in its own")
    p.add_argument("--domain", type=int, metavar="N",
                   help="ROS domain (default: ROS_DOMAIN_ID, or else a free one)")
    p.add_argument("--force-domain", action="store_true",
                   help="start in the given domain although another ktc bringup holds it "
                        "for this namespace (a graph of ours found there is refused even "
                        "so; other participants, the ros2 daemon, RViz, ..., never refuse it)")
    return p


def bringup_main(argv: list[str] | None = None) -> int:
    a = bringup_parser().parse_args(argv)
    opts = GraphOptions(config=a.config, compensator=a.compensator, payload=a.payload,
                        duration=a.duration, stepping=a.stepping or "lockstep",
                        record=a.record, bag_dir=a.bag_dir, bag_name=a.name,
                        executor=a.executor, composed=a.composed, log_dir=a.log_dir,
                        single_loop=a.single_loop,
                        domain=a.domain, force_domain=a.force_domain, kortex=a.kortex,
                        namespace=a.namespace,
                        emulated=a.emulated, only=tuple(a.only) if a.only else None)

    def log(text: str) -> None:
        stream = sys.stderr if text.startswith("ktc: error:") else sys.stdout
        try:
            print(text, file=stream, flush=True)
        except OSError:  # the terminal is gone (SIGHUP, EIO): the stop goes on, unheard
            quiet = open(os.devnull, "w")
            sys.stdout = sys.stderr = quiet

    try:
        graph = Graph(opts, log=log)
    except (ConfigError, ValueError) as exc:
        print(f"ktc: error: {exc}", file=sys.stderr)
        return 2
    try:
        return graph.run()
    except ConfigError as exc:  # a bad ROS_DOMAIN_ID or KTC_ROS_DOMAINS
        print(f"ktc: error: {exc}", file=sys.stderr)
        return 2
