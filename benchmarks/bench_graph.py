"""The ROS graph's figures (prints them; not a test). Each case starts the real processes.

- lockstep: real-time factor of the graph at 1 kHz (3 processes, and composed in 1);
- real time: state-to-command latency (median, p99) and missed deadlines per 10,000 ticks;
- the recorder: joint states published by the bridge against those recorded;
- each with the SingleThreadedExecutor, the MultiThreadedExecutor and the EventsExecutor,
  and the lockstep graph with reliable instead of best-effort streams.

    python benchmarks/bench_graph.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from pathlib import Path

from kinova_torque_ctrl.bringup import Graph, GraphOptions

SUMMARY = re.compile(
    r"(?P<ticks>\d+) ticks .*?(?P<trips>\d+) watchdog trips, (?P<missed>\d+) missed deadlines"
    r".*?(?P<pub>\d+) states published, real-time factor (?P<rtf>[\d.]+)")
LATENCY = re.compile(r"latency median (?P<med>[\d.]+) ms, p99 (?P<p99>[\d.]+) ms")
RECORDED = re.compile(r"/joint_states (\d+)")


def run(label: str, seconds: float, *, stepping="lockstep", executor="single",
        composed=False, record=False, env_extra=None, timeout=None) -> dict | None:
    tmp = Path(tempfile.mkdtemp(prefix="ktc_bench_"))
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", "97")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_LOG_DIR"] = str(tmp / "ros_log")
    env.update(env_extra or {})
    opts = GraphOptions(duration=seconds, stepping=stepping, executor=executor,
                        composed=composed, record=record, bag_dir=tmp, log_dir=tmp / "logs",
                        params={"sim_bridge": {"watchdog_timeout": 0.010}})
    graph = Graph(opts, env=env, log=lambda *_: None)
    graph.start()
    try:
        done = graph.wait(timeout if timeout is not None else 20 + 10 * seconds)
    finally:
        graph.stop(timeout=3)
    bridge = "composed" if composed else "sim_bridge"
    text = graph.log_path(bridge).read_text(errors="replace")
    m = SUMMARY.search(text)
    if done is None or m is None:
        print(f"{label:44s} no result: {'no progress (timeout)' if done is None else done}")
        return None
    r = {k: float(v) for k, v in m.groupdict().items()}
    lat = LATENCY.search(text)
    r.update({k: float(v) for k, v in lat.groupdict().items()} if lat else {"med": None})
    line = f"{label:44s} RTF {r['rtf']:.3f}  trips {r['trips']:.0f}"
    if stepping == "realtime":
        per10k = r["missed"] / max(r["ticks"], 1) * 10000
        line += f"  missed/10k {per10k:.0f}"
        if r["med"] is not None:
            line += f"  latency median {r['med']:.3f} ms  p99 {r['p99']:.3f} ms"
    if record:
        rec = graph.log_path("composed" if composed else "recorder").read_text(errors="replace")
        got = RECORDED.findall(rec)
        if got:
            rec_n = int(got[-1])
            line += (f"  joint states published {r['pub']:.0f} recorded {rec_n} "
                     f"(dropped {r['pub'] - rec_n:.0f})")
    print(line, flush=True)
    return r


def main(argv: list[str] | None = None) -> int:
    a = argparse.ArgumentParser()
    a.add_argument("--quick", action="store_true", help="shorter runs")
    args = a.parse_args(argv)
    s = 3.0 if args.quick else 5.0
    rt = 3.0 if args.quick else 10.0  # 10,000 ticks
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores")
    print("-- lockstep, 3 processes")
    for ex in ("single", "multi", "events"):
        run(f"lockstep 3 proc, {ex}", s if ex != "multi" else 1.0, executor=ex, timeout=40)
    run("lockstep 3 proc, single, reliable streams", s,
        env_extra={"KTC_STREAM_QOS": "reliable"})
    print("-- lockstep, composed (1 process, 1 executor)")
    for ex in ("single", "events"):
        run(f"lockstep composed, {ex}", s, executor=ex, composed=True, timeout=40)
    print("-- real time (1 kHz wall clock), 3 processes")
    for ex in ("single", "multi", "events"):
        run(f"realtime 3 proc, {ex}", rt, stepping="realtime", executor=ex, timeout=40)
    run("realtime composed, events", rt, stepping="realtime", executor="events",
        composed=True, timeout=40)
    print("-- recorder")
    run("lockstep 3 proc + recorder, single", s, record=True)
    run("realtime 3 proc + recorder, single", rt, stepping="realtime", record=True)
    run("lockstep composed + recorder, events", s, executor="events", composed=True,
        record=True, timeout=40)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
