"""The ROS graph's figures, each spin path beside rclpy's stock SingleThreadedExecutor
measured in the same run (prints them; not a test). Every case starts the real processes.

- lockstep: real-time factor of the graph at 1 kHz (3 processes, with the recorder, and
  composed in 1 process);
- real time: state-to-command latency (median, p99), missed deadlines per 10,000 ticks,
  held steps and watchdog trips, with the normal scheduler and with SCHED_FIFO 50 for the
  three control nodes (the recorder, an observer, stays on the normal scheduler);
- the recorder: joint states the bridge published against those recorded;
- real time: the age of the q̈c each command used (the inner loop's zero-order hold, from the
  recorded diagnostics): median and p90, and the share older than two ticks (the
  "a tick or two" of test/graph/test_graph_realtime.py, which only bounds it loosely);
- tracking: the real-time run's RMSE beside the lockstep run's of the same protocol;
- with `--single-loop`, only this: the single loop (`ktc bringup --single-loop`: the task
  QP and the inner loop in the bridge's cycle) beside the separate nodes, in turn in the
  same run: the lockstep factor, and in real time (normal scheduler, then SCHED_FIFO 50)
  the missed deadlines and the share of commanded steps on their own state's command.

    python benchmarks/bench_graph.py [--quick] [--single-loop]   # make bench-graph
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinova_torque_ctrl.apps.analysis import analyse_bag
from kinova_torque_ctrl.bag import read_messages
from kinova_torque_ctrl.cli.bringup.plan import GraphOptions
from kinova_torque_ctrl.cli.bringup.supervisor import Graph
from kinova_torque_ctrl.interfaces import messages as msgs
from kinova_torque_ctrl.system.config import DEFAULT_RATE_HZ

SUMMARY = re.compile(
    r"(?P<ticks>\d+) ticks \((?P<commanded>\d+) commanded, (?P<held>\d+) held, "
    r"(?P<unanswered>\d+) unanswered\), (?P<trips>\d+) watchdog trips, "
    r"(?P<missed>\d+) missed deadlines.*?(?P<pub>\d+) states published, "
    r"real-time factor (?P<rtf>[\d.]+)")
LATENCY = re.compile(r"latency median (?P<med>[\d.]+) ms, p99 (?P<p99>[\d.]+) ms")
IN_CYCLE = re.compile(r"(?P<in_cycle>\d+) of the (?P<of>\d+) commanded steps on the command "
                      r"answering their own state")
RECORDED = re.compile(r"/joint_states (\d+)")
FAST_REFERENCE = {"settle_time": 0.1, "approach_time": 0.6, "ramp_time": 0.5}
# SCHED_FIFO for the control path only. The recorder at FIFO 10 (above the normal processes)
# was worse, measured: 220-306 missed deadlines and 19 watchdog trips per 20,000 ticks against
# 9-16 and 0-1 at the normal priority (it starves the kernel's normal-priority softirq work
# that delivers the loopback packets).
CONTROL_NODES = ("sim_bridge", "task_qp", "inner_loop")


@dataclass
class Result:
    rtf: float
    ticks: int
    held: int
    trips: int
    missed: int
    published: int
    median_ms: float | None = None
    p99_ms: float | None = None
    dropped: int | None = None
    rmse_mm: float | None = None
    ages_ms: np.ndarray | None = None  # real time: the q̈c age of every recorded command
    in_cycle: float | None = None  # share of commanded steps on their own state's command

    @property
    def missed_per_10k(self) -> float:
        return self.missed / max(self.ticks, 1) * 10000


def run(seconds: float, *, stepping="lockstep", executor="lean", composed=False,
        record=False, fifo=0, domain=97, single_loop=False) -> Result | str:
    tmp = Path(tempfile.mkdtemp(prefix="ktc_bench_"))
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_LOG_DIR"] = str(tmp / "ros_log")
    # Track the circle for the whole run (the protocol's ramp ends at 1.2 s; 2 rad/s).
    periods = max(1, int((seconds - 1.5) * 2.0 / (2 * np.pi)))
    params: dict[str, dict] = {"task_qp": {"reference": {**FAST_REFERENCE,
                                                         "periods": periods}}}
    if fifo:
        for n in CONTROL_NODES:
            params.setdefault(n, {})["rt_priority"] = fifo
    opts = GraphOptions(duration=seconds, stepping=stepping, executor=executor,
                        composed=composed, record=record, bag_dir=tmp, log_dir=tmp / "logs",
                        params=params, single_loop=single_loop)
    graph = Graph(opts, env=env, log=lambda *_: None)
    graph.start()
    try:
        done = graph.wait(30 + 6 * seconds)
    finally:
        graph.stop(timeout=3)
    bridge = "composed" if composed else "sim_bridge"
    text = graph.log_path(bridge).read_text(errors="replace")
    m = SUMMARY.search(text)
    if done is None or m is None:
        return "no progress (timeout)" if done is None else f"no result ({done})"
    g = {k: float(v) for k, v in m.groupdict().items()}
    r = Result(rtf=g["rtf"], ticks=int(g["ticks"]), held=int(g["held"] + g["unanswered"]),
               trips=int(g["trips"]), missed=int(g["missed"]), published=int(g["pub"]))
    cyc = IN_CYCLE.findall(text)
    if cyc:
        r.in_cycle = int(cyc[-1][0]) / max(int(cyc[-1][1]), 1)
    lat = LATENCY.search(text)
    if lat:
        r.median_ms, r.p99_ms = float(lat["med"]), float(lat["p99"])
    if record:
        rec = graph.log_path("composed" if composed else "recorder").read_text(errors="replace")
        got = RECORDED.findall(rec)
        if got:
            r.dropped = r.published - int(got[-1])
        if graph.bag is not None and graph.bag.exists() and stepping == "realtime":
            r.ages_ms = np.array([msgs.read_diagnostics(b.message).qdd_c_age * 1e3
                                  for b in read_messages(graph.bag, topics=[msgs.DIAGNOSTICS])])
        if graph.bag is not None and graph.bag.exists():
            try:
                a = analyse_bag(graph.bag)
                r.rmse_mm = float(np.linalg.norm(list(a.rmse_mm.values())))
            except Exception as exc:  # a bag that ended before tracking: say so, go on
                print(f"  (no RMSE: {exc})")
    return r


def fmt(r: Result | str, what: str) -> str:
    if isinstance(r, str):
        return r
    if what == "rtf":
        return f"{r.rtf:.2f}x"
    if what == "latency":
        return "n/a" if r.median_ms is None else f"{r.median_ms:.2f} / {r.p99_ms:.2f} ms"
    if what == "missed":
        return f"{r.missed_per_10k:.0f}"
    if what == "held":
        return f"{r.held} held, {r.trips} trips"
    if what == "dropped":
        return "n/a" if r.dropped is None else f"{r.dropped} of {r.published}"
    if what == "age":
        if r.ages_ms is None or r.ages_ms.size == 0:
            return "n/a"
        past = float(np.mean(r.ages_ms > 2 * 1e3 / DEFAULT_RATE_HZ + 1e-6))
        return (f"{np.median(r.ages_ms):.1f} / {np.percentile(r.ages_ms, 90):.1f} ms, "
                f"{past:.0%} > 2 ticks")
    if what == "rmse":
        return "n/a" if r.rmse_mm is None else f"{r.rmse_mm:.2f} mm"
    if what == "in_cycle":
        return "n/a" if r.in_cycle is None else f"{r.in_cycle:.1%}"
    raise ValueError(what)


def ratio(a: Result | str, b: Result | str) -> str:
    if isinstance(a, str) or isinstance(b, str) or b.rtf == 0:
        return ""
    return f"{a.rtf / b.rtf:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs (CI)")
    ap.add_argument("--paths", default="lean,single", help="spin paths, the first is ours")
    ap.add_argument("--single-loop", action="store_true",
                    help="only the single loop beside the separate nodes")
    ap.add_argument("--rounds", type=int, default=3, help="--single-loop: rounds of each")
    args = ap.parse_args(argv)
    if args.single_loop:
        return single_loop_table(3.0 if args.quick else 6.0, 3.0 if args.quick else 20.0,
                                 args.rounds)
    lock_s = 3.0 if args.quick else 6.0
    rt_s = 3.0 if args.quick else 60.0
    paths = args.paths.split(",")
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, lockstep runs {lock_s} s, "
          f"real-time runs {rt_s} s of sim time", flush=True)
    rows: list[tuple[str, str, dict[str, Result | str]]] = []

    def case(label: str, what: str, **kw) -> None:
        res = {}
        for p in paths:
            res[p] = run(executor=p, **kw)
            print(f"  {label:44s} {p:7s} {fmt(res[p], what)}", flush=True)
        rows.append((label, what, res))

    case("lockstep, 3 processes: real-time factor", "rtf", seconds=lock_s)
    case("lockstep, 3 processes + recorder: factor", "rtf", seconds=lock_s, record=True)
    rows.append(("  ... joint states not recorded", "dropped", rows[-1][2]))
    case("lockstep, composed (1 process): factor", "rtf", seconds=lock_s, composed=True)
    for fifo, tag in ((0, "normal scheduler"), (50, "SCHED_FIFO 50")):
        case(f"real time, 3 proc, {tag}: latency med/p99", "latency", seconds=rt_s,
             stepping="realtime", record=True, fifo=fifo)
        res = rows[-1][2]
        rows.append(("  ... missed deadlines per 10,000 ticks", "missed", res))
        rows.append(("  ... held steps, watchdog trips", "held", res))
        rows.append(("  ... joint states not recorded", "dropped", res))
        rows.append(("  ... q̈c age median / p90, share > 2 ticks", "age", res))
        rows.append(("  ... tracking RMSE (norm of x, y, z)", "rmse", res))
    case("lockstep + recorder, as long: tracking RMSE", "rmse", seconds=rt_s, record=True)

    print("\n| case | " + " | ".join(paths) + " | ratio |")
    print("|---|" + "---|" * (len(paths) + 1))
    for label, what, res in rows:
        cells = [fmt(res[p], what) for p in paths]
        extra = ratio(res[paths[0]], res[paths[-1]]) if what == "rtf" else ""
        print(f"| {label.strip()} | " + " | ".join(cells) + f" | {extra} |")
    return 0


def single_loop_table(lock_s: float, rt_s: float, rounds: int) -> int:
    """The single loop beside the separate nodes (module docstring), `rounds` of each in
    turn; the medians of the rounds and their range."""
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, lockstep runs {lock_s} s, "
          f"real-time runs {rt_s} s of sim time, {rounds} rounds each, in turn", flush=True)
    shapes = {"separate nodes": False, "single loop": True}
    cases = [("lockstep: real-time factor", dict(seconds=lock_s), ("rtf",)),
             ("real time, normal scheduler", dict(seconds=rt_s, stepping="realtime"),
              ("missed", "in_cycle", "held")),
             ("real time, SCHED_FIFO 50", dict(seconds=rt_s, stepping="realtime", fifo=50),
              ("missed", "in_cycle", "held"))]
    results: dict[tuple[str, str], list[Result]] = {}
    for label, kw, _ in cases:
        for k in range(rounds):
            for shape, single in shapes.items():
                r = run(single_loop=single, **kw)
                print(f"  {label:32s} {shape:15s} round {k + 1}: "
                      + (r if isinstance(r, str) else
                         f"{fmt(r, 'rtf')}, {fmt(r, 'missed')} missed/10k, "
                         f"{fmt(r, 'in_cycle')} in cycle, {fmt(r, 'held')}"), flush=True)
                if not isinstance(r, str):
                    results.setdefault((label, shape), []).append(r)

    def cell(rs: list[Result], what: str) -> str:
        if not rs:
            return "n/a"
        if what == "rtf":
            v = [r.rtf for r in rs]
            return f"{min(v):.2f}–{max(v):.2f}× (**{np.median(v):.2f}×**)"
        if what == "missed":
            v = [r.missed_per_10k for r in rs]
            return f"{min(v):.0f}–{max(v):.0f} (**{np.median(v):.0f}**) missed / 10,000"
        if what == "in_cycle":
            v = [r.in_cycle or 0.0 for r in rs]
            return f"{min(v):.1%}–{max(v):.1%} in their cycle"
        return f"{sum(r.held for r in rs)} held, {sum(r.trips for r in rs)} trips"

    print("\n| case | " + " | ".join(shapes) + " |")
    print("|---|" + "---|" * len(shapes))
    for label, _, whats in cases:
        for what in whats:
            print(f"| {label} ({what}) | "
                  + " | ".join(cell(results.get((label, s), []), what) for s in shapes) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
