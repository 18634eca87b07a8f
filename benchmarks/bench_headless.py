"""The headless core's speed (issue 13, item 1) beside baselines measured in the same run.

Prints figures; not a test. Four measurements, each as wall time and as the thread's CPU
time (the host is shared: wall time counts the ticks another process took, CPU time
much less so), medians over rounds that alternate between what is compared:

- the controller tick (task QP + inner loop, `TaskController.step` + `InnerLoop.step`) on
  the states of a closed-loop PF run, the numpy tick and the compiled one (`/**.tick`,
  control/tick_kernels.py; each its own objects, where the tree has it), beside a *minimal
  loop of the same maths* on the
  same states (the Pinocchio terms, the task's unconstrained solution H q̈ = −c by a dense
  solve, PF's torque): the issue's 135–144 µs and 83–91 µs came from one quiet machine,
  so `machine factor` = minimal loop here / 87 µs turns our figures into that machine's;
- the recording: the same ticks recorded by `TickRecorder` (arrays, CDR from the wire
  encoders, `BagWriter.write_batch`) and by the per-message path it replaced
  (`HeadlessRun._record`: ROS message objects, rclpy's serialisation, one mcap call
  each), µs a tick, alternating blocks of ticks;
- the headless run's real-time factor without and with its bag;
- with `--baseline DIR` (a checkout of an earlier revision, e.g. `git archive REV | tar -x
  -C DIR`), the tick and the run of that tree too, in the same alternation (the same
  machine's same minutes), so that a change of the code shows beside the host's noise.

Aims (the issue's, on the quiet machine; here after the machine factor): tick median
<= 100 µs with the QP, recording <= 50 µs a tick, headless >= 10x real time without the
bag and >= 5x with it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "78")

HERE = Path(__file__).resolve().parents[1]
REFERENCE_MINIMAL_US = 87.0  # the minimal loop on the quiet machine (83-91 µs)
AIM_TICK_US, AIM_RECORD_US, AIM_BARE_X, AIM_BAG_X = 100.0, 50.0, 10.0, 5.0


def _clock():
    return time.perf_counter_ns, time.thread_time_ns


def states(seconds: float):
    """(HeadlessRun, [(st, out, il)]) of a closed-loop PF run of `seconds`."""
    from kinova_torque_ctrl.apps.config import load_setup
    from kinova_torque_ctrl.apps.experiment import HeadlessRun
    run = HeadlessRun(load_setup())
    ticks: list = []
    run.run(None, duration=seconds, on_tick=lambda k, s, o, il: ticks.append((s, o, il)))
    return run, ticks


def tick_times(seconds: float) -> dict[str, list[float]]:
    """The numpy tick, the minimal loop and the compiled tick on the states of one run
    (interleaved per tick, in an order that rotates tick by tick)."""
    import dataclasses

    import pinocchio as pin

    from kinova_torque_ctrl.apps.experiment import HeadlessRun
    run, ticks = states(seconds)
    setup = run.setup
    model, dt = run.model, setup.dt
    # Each path its own controller objects; a tree from before the compiled tick has the
    # numpy one alone.
    has_compiled = hasattr(setup, "tick")
    paths = {"tick": HeadlessRun(dataclasses.replace(setup, tick="numpy"))
             if has_compiled else run}
    if has_compiled:
        paths["comp"] = HeadlessRun(dataclasses.replace(setup, tick="compiled"))
    for r in paths.values():
        r.task.start(ticks[0][0].t, ticks[0][0].q)  # a fresh reference and QP state
        r.inner.restart()
    inner = paths["tick"].inner
    m, d, tool = model.model, model.data, model.tool_id
    cfg = setup.task
    w_post = cfg.posture_weight
    home = np.asarray(cfg.home_q, dtype=float)
    eye = np.eye(7)
    wall, cpu = _clock()
    out: dict[str, list[float]] = {f"{k}_{c}": [] for k in (*paths, "min")
                                   for c in ("wall", "cpu")}
    qd_c = None

    def tick(name: str, s) -> None:
        task, loop = paths[name].task, paths[name].inner
        t0, c0 = wall(), cpu()
        res = task.step(s.t, s.q, s.qd)
        loop.step(s.q, s.qd, res.qdd_c, s.tau_applied, dt, dyn=res.dyn)
        out[f"{name}_wall"].append((wall() - t0) / 1e3)
        out[f"{name}_cpu"].append((cpu() - c0) / 1e3)

    def minimal(s, o) -> None:
        """The same terms, the task's unconstrained optimum, PF's torque."""
        nonlocal qd_c
        t1, c1 = wall(), cpu()
        qp = model.to_pinocchio(s.q)
        pin.forwardKinematics(m, d, qp, s.qd, np.zeros(7))
        pin.computeJointJacobians(m, d)
        pin.updateFramePlacement(m, d, tool)
        J = pin.getFrameJacobian(m, d, tool, pin.LOCAL_WORLD_ALIGNED)[:3]
        a = pin.getFrameClassicalAcceleration(m, d, tool, pin.LOCAL_WORLD_ALIGNED).linear
        x = d.oMf[tool].translation
        M = pin.crba(m, d, qp)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(m, d, qp, s.qd)
        g = pin.computeGeneralizedGravity(m, d, qp)
        r = o.reference
        xdd = r.acceleration + cfg.dd * (r.velocity - J @ s.qd) + cfg.dp * (r.position - x)
        qdd_p = cfg.posture_kp * (home - s.q) - cfg.posture_kd * s.qd
        H = 2 * J.T @ J + 2 * w_post * eye
        c = 2 * J.T @ (a - xdd) - 2 * w_post * qdd_p
        qdd = np.linalg.solve(H, -c)
        qd_c = s.qd.copy() if qd_c is None else qd_c + qdd * dt
        K = inner.pf.k_mass * M + inner.pf.k_identity * eye
        _tau = M @ qdd + C @ s.qd + g + (C + K) @ (qd_c - s.qd)
        t2, c2 = wall(), cpu()
        out["min_wall"].append((t2 - t1) / 1e3)
        out["min_cpu"].append((c2 - c1) / 1e3)

    steps = [*(lambda s, o, n=n: tick(n, s) for n in paths), minimal]
    for k, (s, o, _) in enumerate(ticks):
        for i in range(len(steps)):
            steps[(k + i) % len(steps)](s, o)
    skip = len(ticks) // 8  # the first eighth: caches, the QP's first solves
    return {k: v[skip:] for k, v in out.items()}


def recording_times(seconds: float, rounds: int) -> dict[str, list[float]]:
    """µs a tick to record the same ticks: TickRecorder (if this tree has it) and the
    per-message path, alternating blocks of ticks, each into its own bag."""
    from kinova_torque_ctrl.apps.experiment import LATCHED_QOS, HeadlessRun
    from kinova_torque_ctrl.bag import BEST_EFFORT_QOS, BagWriter
    from kinova_torque_ctrl.interfaces import messages as msgs
    try:  # a tree from before it has none
        recorder_class: Any = importlib.import_module(
            "kinova_torque_ctrl.apps.tick_recorder").TickRecorder
    except ImportError:
        recorder_class = None
    _, ticks = states(seconds)
    wall, cpu = _clock()
    out: dict[str, list[float]] = {"new_wall": [], "new_cpu": [], "old_wall": [],
                                   "old_cpu": []}
    with tempfile.TemporaryDirectory() as tmp:
        bags = {}
        for name in ("new", "old"):
            b = BagWriter(Path(tmp) / f"{name}.mcap")
            for topic, type_name in msgs.TOPIC_TYPES.items():
                if topic != msgs.CLOCK:
                    b.add_topic(topic, type_name, LATCHED_QOS if topic in msgs.LATCHED_TOPICS
                                else BEST_EFFORT_QOS)
            bags[name] = b
        rec: Any = recorder_class(bags["new"]) if recorder_class is not None else None
        per = max(1, len(ticks) // rounds)
        for r in range(rounds):
            block = ticks[r * per:(r + 1) * per]
            for name in ("new", "old") if r % 2 == 0 else ("old", "new"):
                if name == "new" and rec is None:
                    continue
                t0, c0 = wall(), cpu()
                for s, o, il in block:
                    t_ns = msgs.s_to_ns(s.t)
                    if name == "new":
                        rec.add(t_ns, s, o, il)
                    else:
                        HeadlessRun._record(bags["old"], s, o, il)
                if name == "new":
                    rec.flush()
                out[f"{name}_wall"].append((wall() - t0) / 1e3 / len(block))
                out[f"{name}_cpu"].append((cpu() - c0) / 1e3 / len(block))
        for b in bags.values():
            b.close()
    return out


def run_factors(seconds: float) -> dict[str, float]:
    """Real-time factors of one headless run without and with its bag (wall and CPU)."""
    from kinova_torque_ctrl.apps.config import load_setup
    from kinova_torque_ctrl.apps.experiment import HeadlessRun
    run = HeadlessRun(load_setup())
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, bag in (("bare", None), ("bag", Path(tmp) / "b.mcap")):
            c0 = time.process_time()
            res = run.run(bag, duration=seconds)
            out[f"{name}_wall"] = res.sim_time_s / res.wall_time_s
            out[f"{name}_cpu"] = res.sim_time_s / (time.process_time() - c0)
    return out


def worker(args: argparse.Namespace) -> None:
    sys.path.insert(0, str(Path(args.tree).resolve()))
    result = {"ticks": tick_times(args.tick_seconds),
              "run": run_factors(args.run_seconds)}
    if args.recording:
        result["recording"] = recording_times(args.tick_seconds, 8)
    print(json.dumps(result))


def _measure(tree: Path, args: argparse.Namespace, recording: bool) -> dict:
    cmd = [sys.executable, __file__, "--worker", "--tree", str(tree),
           "--tick-seconds", str(args.tick_seconds), "--run-seconds", str(args.run_seconds)]
    if recording:
        cmd.append("--recording")
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        sys.exit(f"bench_headless: the worker for {tree} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _pool(runs: list[dict], key: str) -> dict[str, list[float]]:
    """The samples of `key` ("ticks", "recording") of every round, per series."""
    return {k: [x for g in runs for x in g[key][k]] for k in runs[0][key]}


def _pct(a: list[float], p: float) -> float:
    return float(np.percentile(a, p))


def _load() -> str:
    try:
        return "load average " + " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "load average unknown"


def _verdict(value: float, aim: float, below: bool) -> str:
    if below:
        ok = value <= aim
        return (f"met ({aim - value:.0f} under)" if ok
                else f"missed by {value - aim:.0f} ({value / aim:.2f}x the aim)")
    ok = value >= aim
    return (f"met ({value / aim:.2f}x the aim)" if ok
            else f"missed: {value:.1f}x ({value / aim:.2f} of the aim)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", type=Path, help="a checkout of an earlier revision")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--tick-seconds", type=float, default=2.0)
    ap.add_argument("--run-seconds", type=float, default=3.0)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--recording", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--tree", default=str(HERE), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args)
        return
    trees = {"this tree": HERE}
    if args.baseline is not None:
        if not (args.baseline / "kinova_torque_ctrl").is_dir():
            sys.exit(f"bench_headless: {args.baseline}: not a checkout of this package")
        trees["baseline"] = args.baseline
    print(f"headless core benchmark, {args.rounds} rounds, {_load()} at the start")
    got: dict[str, list[dict]] = {name: [] for name in trees}
    for r in range(args.rounds):
        order = list(trees) if r % 2 == 0 else list(reversed(trees))
        for name in order:
            got[name].append(_measure(trees[name], args, recording=name == "this tree"))
    print(f"  ({_load()} at the end: the host is shared; CPU time is the steadier figure)")
    this = got["this tree"]
    pooled = _pool(this, "ticks")
    factor = float(np.median(pooled["min_cpu"])) / REFERENCE_MINIMAL_US
    print(f"machine factor (minimal loop CPU median / {REFERENCE_MINIMAL_US:.0f} µs): "
          f"{factor:.2f}")
    print("controller tick, µs (median / p99), CPU time [wall]:")
    for name, runs in got.items():
        t = _pool(runs, "ticks")
        print(f"  {name:9s}: tick {np.median(t['tick_cpu']):7.1f} / {_pct(t['tick_cpu'], 99):7.1f}"
              f"  [{np.median(t['tick_wall']):7.1f} / {_pct(t['tick_wall'], 99):7.1f}]"
              f"   minimal loop {np.median(t['min_cpu']):6.1f}"
              f"   tick / minimal {np.median(t['tick_cpu']) / np.median(t['min_cpu']):.2f}")
        if "comp_cpu" in t:
            print(f"  {'':9s}  compiled tick {np.median(t['comp_cpu']):7.1f} / "
                  f"{_pct(t['comp_cpu'], 99):7.1f}  [{np.median(t['comp_wall']):7.1f} / "
                  f"{_pct(t['comp_wall'], 99):7.1f}]   compiled / minimal "
                  f"{np.median(t['comp_cpu']) / np.median(t['min_cpu']):.2f}, numpy / "
                  f"compiled {np.median(t['tick_cpu']) / np.median(t['comp_cpu']):.2f}")
    # The aim is the default tick's: the compiled one where the tree has it.
    tick_scaled = float(np.median(pooled.get("comp_cpu", pooled["tick_cpu"]))) / factor
    print(f"  aim tick median <= {AIM_TICK_US:.0f} µs on the quiet machine: here "
          f"{tick_scaled:.0f} µs scaled, {_verdict(tick_scaled, AIM_TICK_US, True)}")
    rec = _pool(this, "recording")
    new, old = float(np.median(rec["new_cpu"])), float(np.median(rec["old_cpu"]))
    print(f"recording, µs a tick (median of {len(rec['new_cpu'])} blocks), CPU [wall]: "
          f"TickRecorder {new:.1f} [{np.median(rec['new_wall']):.1f}], per-message path "
          f"{old:.1f} [{np.median(rec['old_wall']):.1f}]: {old / new:.1f}x less")
    print(f"  aim <= {AIM_RECORD_US:.0f} µs a tick: here {new / factor:.0f} µs scaled (the "
          f"per-message path {old / factor:.0f}), {_verdict(new / factor, AIM_RECORD_US, True)}")
    print("headless run, real-time factor (median), CPU [wall]:")
    for name, runs in got.items():
        f = {k: float(np.median([g["run"][k] for g in runs])) for k in runs[0]["run"]}
        print(f"  {name:9s}: without the bag {f['bare_cpu']:5.2f}x [{f['bare_wall']:5.2f}x]"
              f"   with it {f['bag_cpu']:5.2f}x [{f['bag_wall']:5.2f}x]")
    f = {k: float(np.median([g["run"][k] for g in this])) for k in this[0]["run"]}
    print(f"  aims on the quiet machine (x machine factor): without the bag "
          f"{f['bare_cpu'] * factor:.1f}x, {_verdict(f['bare_cpu'] * factor, AIM_BARE_X, False)};"
          f" with it {f['bag_cpu'] * factor:.1f}x, "
          f"{_verdict(f['bag_cpu'] * factor, AIM_BAG_X, False)}")


if __name__ == "__main__":
    main()
