"""The Kortex bridge against the emulated arm: the core's cycle time, the 1 kHz cycle's
period with the node running on the graph, and its jitter, overruns and state→command
latency with and without SCHED_FIFO (prints only).

    .venv/bin/python benchmarks/bench_kortex.py [--cycles N] [--seconds S]
        [--jitter-seconds S] [--rt-priority P] [--parts core,designs,jitter] [--core-only]
        [--arms emulated,standin,latency] [--shapes separate,single]

1. `KortexBridge.step` in this process, `cycles` 1 kHz cycles of gravity compensation: the
   whole step (bridge + emulated arm, i.e. + MuJoCo step and Kortex-unit conversions), the
   emulated arm's `send` alone, and so the bridge's own share. On the real arm `send` is a
   blocking UDP Refresh that Kinova puts at 1–2 ms from Python.
2. The period of the 1 kHz cycle (median, p99, max; cycles later than 1.5 periods) for S s
   with the node publishing /joint_states and a controller stand-in in this process
   answering every state with a gravity command on /effort_command, for:
   - `process`: the node as it is, the cycle in its ROS-free child process;
   - `thread`: the former design, the cycle in a thread of the ROS node's process that
     publishes itself (rebuilt here, `--old-node`: the same loop, bridge and encoder);
   each as is and with one 200 ms stall of the node's ROS side holding the GIL (what a
   stalled `rcl_publish` does; KTC_KORTEX_TEST_STALL: in the node's publish path, in the
   rebuilt one's command callback; with the GIL held, either stops every thread of that
   process, and only that process). Also: the step time, the command age
   when the cycle takes it (from the state's stamp: the graph's round trip plus the wait for
   the next cycle), and the state's age when the controller gets it.
3. The cyclic exchange's timing, `jitter-seconds` s (default 20) per configuration, normal
   scheduler and SCHED_FIFO (`rt-priority`, default 80 as in config/gen3_kortex.yaml: the
   node at P, its cyclic process at P + 1, the answering node at P), each beside its
   baseline measured in the same run: a bare 1 kHz `Deadlines` sleep loop in a process of
   its own at the same scheduling (what this machine's timer gives a Python loop). Per
   configuration: the period jitter |period − 1 ms| (median, p99, worst, µs; every cycle,
   from the state records the node receives: a wrapper of the node, `--recording-node`,
   keeps them), overruns per 10,000 cycles (a deadline already past when the cycle went to
   sleep) and cycles later than 1.5 ms, and the state→command latency through the graph
   (kortex_bridge emulated + the minimal answering node below): the command's age when the
   cycle takes it (from the state's stamp: the round trip plus the wait for the next
   cycle), and in cycles, from the records' command stamps (1: answered at the next cycle;
   states never answered: superseded on the way). The aim (SCHED_FIFO: p99 jitter ≤ 100 µs,
   0 overruns per 10,000) is printed beside, with the margin by which it is met or missed.
   With `--arms`, part 3 runs once per arm behind the node (`ARMS`): the emulated arm, or
   the real arm's client (`KortexApiArm`) on the kortex_api stand-in answering at once or
   with a Gen3's Refresh latency. With `--shapes separate,single`, each arm also with the
   single loop (`single_loop: true`: the task QP and the inner loop in the cyclic process,
   each cycle on the state it read; the answering node then only observes), in the same
   run: the share of commands applied at the next cycle is then the single loop's own.
   SCHED_FIFO runs are bounded (every loop sleeps each cycle, and the run ends after S s);
   where the system refuses FIFO the run says so and the figures are the normal scheduler's.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from kinova_torque_ctrl.control.safety import SafeHold
from kinova_torque_ctrl.hardware.bridge_core import KortexBridge, KortexBridgeConfig
from kinova_torque_ctrl.hardware.emulated_arm import EmulatedKortexArm
from kinova_torque_ctrl.model import RobotModel
from kinova_torque_ctrl.sim.plant import MujocoPlant
from kinova_torque_ctrl.sim.plant_config import PlantConfig
from kinova_torque_ctrl.system.realtime import Deadlines

DOMAIN = 119
STALL = "2.0,0.2"  # 2 s after the first command, the ROS thread holds the GIL for 200 ms


class TimedArm(EmulatedKortexArm):
    """The emulated arm, timing its own `send`."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.send_times: list[float] = []

    def send(self, command, timeout):
        t0 = time.perf_counter()
        try:
            return super().send(command, timeout)
        finally:
            self.send_times.append(time.perf_counter() - t0)


def stats(x: np.ndarray) -> str:
    us = np.asarray(x) * 1e6
    return f"median {np.median(us):7.1f} µs, p99 {np.percentile(us, 99):7.1f} µs"


def bench_core(n: int) -> None:
    model = RobotModel()
    arm = TimedArm(MujocoPlant(PlantConfig()))
    bridge = KortexBridge(arm, SafeHold(model, 5.0), KortexBridgeConfig(), log=lambda lv, msg: None)
    fb = bridge.start(0.0)
    arm.send_times.clear()
    tau = model.gravity(fb.q)
    step = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fb = bridge.step(tau, (i + 1) * 1e-3)
        step[i] = time.perf_counter() - t0
        tau = model.gravity(fb.q)  # the controller's share: not timed
    send = np.asarray(arm.send_times[-n:])
    bridge.close()
    print(f"1. KortexBridge.step, {n} cycles against the emulated arm, in this process")
    print(f"  step (bridge + emulated arm): {stats(step)}")
    print(f"  emulated arm send alone:      {stats(send)}")
    print(f"  bridge core share:            {stats(step - send)}")
    print(f"  {bridge.stats.summary()}")


# -- the former design, rebuilt: the cycle in a thread of the node's process ------------------
def old_node_main(argv: list[str]) -> int:
    """`--old-node`: the emulated arm's cycle in a thread that publishes /joint_states itself
    (the node before the cyclic process), with the same statistics as the child's."""
    import ctypes

    import rclpy
    from sensor_msgs.msg import JointState

    from kinova_torque_ctrl.hardware.cyclic.stats import CycleStats
    from kinova_torque_ctrl.interfaces import messages as m
    from kinova_torque_ctrl.interfaces import wire
    from kinova_torque_ctrl.nodes.common import STREAM_QOS, GraphNode, spin

    stall_spec = os.environ.get("KTC_KORTEX_TEST_STALL", "")

    class OldNode(GraphNode):
        def __init__(self) -> None:
            super().__init__("kortex_bridge")
            model = RobotModel()
            self.bridge = KortexBridge(EmulatedKortexArm(MujocoPlant(PlantConfig())),
                                       SafeHold(model, 5.0), KortexBridgeConfig(),
                                       log=lambda lv, msg: None)
            self.enc = wire.JointStateEncoder()
            self.pub = self.create_publisher(JointState, m.JOINT_STATES, STREAM_QOS)
            self.create_subscription(JointState, m.EFFORT_COMMAND, self.on_command,
                                     STREAM_QOS, raw=True)
            self.pending: tuple[np.ndarray, int] | None = None
            self.lock = threading.Lock()
            self.stop = threading.Event()
            self.stats = CycleStats(self.bridge.config.period)
            self.overruns = 0
            self.first_cmd: float | None = None
            self.stalled = False
            self.last_stamp = 0
            self.bridge.start(time.monotonic())
            self.thread = threading.Thread(target=self.run, daemon=True)
            self.thread.start()

        def on_command(self, data: bytes) -> None:
            msg = wire.decode_joint_state(data)
            now = time.monotonic()
            if self.first_cmd is None:
                self.first_cmd = now
            if stall_spec and not self.stalled:
                after, _, seconds = stall_spec.partition(",")
                if now - self.first_cmd >= float(after):
                    self.stalled = True
                    ctypes.PyDLL(None).usleep(ctypes.c_uint(int(float(seconds) * 1e6)))
            with self.lock:
                self.pending = (msg.arrays()[2], msg.stamp_ns)

        def run(self) -> None:
            b, period = self.bridge, self.bridge.config.period
            prev = time.monotonic()
            deadlines = Deadlines(period, prev)
            first = True
            while not self.stop.is_set() and b.active and rclpy.ok():
                now = time.monotonic()
                with self.lock:
                    got, self.pending = self.pending, None
                tau = None
                if got is not None:
                    tau, stamp = got
                    if stamp != self.last_stamp:
                        age = (time.time_ns() - stamp) * 1e-9
                        if 0 <= age < 1:
                            self.stats.add_age(age)
                        self.last_stamp = stamp
                fb = b.step(tau, now)
                step = time.monotonic() - now
                if not first:
                    self.stats.add(now - prev, step, now)
                first = False
                prev = now
                self.pub.publish(self.enc.encode(self.get_clock().now().nanoseconds, fb.q,
                                                 fb.qd, fb.tau_command))
                deadlines.advance()
                if not deadlines.sleep():
                    self.overruns += 1

        def on_shutdown(self) -> None:
            self.stop.set()
            self.thread.join(1.0)
            self.bridge.close()
            d = {"bridge": self.bridge.stats.summary(), "overruns": self.overruns,
                 "cycles": self.bridge.stats.cycles, **self.stats.to_dict()}
            print("old design summary (json): " + json.dumps(d), file=sys.stderr, flush=True)

    return spin(OldNode, argv)


# -- the graph run ----------------------------------------------------------------------------
class Controller:
    """The controller's place: answers each /joint_states with gravity on /effort_command
    (raw bytes, the lean executor), and keeps each state's age on arrival; `answer` False:
    it only observes (the single loop commands the arm itself, and its inner loop refuses a
    second command source)."""

    def __init__(self, answer: bool = True) -> None:
        import rclpy
        from sensor_msgs.msg import JointState

        from kinova_torque_ctrl.interfaces import messages as m
        from kinova_torque_ctrl.interfaces import wire
        from kinova_torque_ctrl.nodes.common import STREAM_QOS, GraphNode
        from kinova_torque_ctrl.nodes.lean_executor import LeanExecutor

        self.model = RobotModel()
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.node = GraphNode("bench_kortex_controller", context=self.ctx)
        enc = wire.JointStateEncoder(fields=("effort",))
        pub = (self.node.create_publisher(JointState, m.EFFORT_COMMAND, STREAM_QOS)
               if answer else None)
        self.ages: list[float] = []
        self.arrivals: list[float] = []

        def on_state(data: bytes) -> None:
            st = wire.decode_joint_state(data)
            self.ages.append((time.time_ns() - st.stamp_ns) * 1e-9)
            self.arrivals.append(time.monotonic())
            if pub is not None:
                pub.publish(enc.encode(st.stamp_ns, self.model.gravity(st.position)))

        self.node.create_subscription(JointState, m.JOINT_STATES, on_state, STREAM_QOS,
                                      raw=True)
        self.ex = LeanExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)

    def spin_until(self, done, timeout: float) -> None:
        end = time.monotonic() + timeout
        while not done() and time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        import rclpy

        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def run_graph(design: str, seconds: float, stall: bool) -> dict:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=str(DOMAIN), PYTHONUNBUFFERED="1")
    if stall:
        env["KTC_KORTEX_TEST_STALL"] = STALL
    if design == "process":
        cmd = [sys.executable, "-m", "kinova_torque_ctrl.nodes.kortex_bridge", "--ros-args",
               "-p", "emulated:=true"]
        marker = "cyclic process summary (json): "
    else:
        cmd = [sys.executable, os.path.abspath(__file__), "--old-node"]
        marker = "old design summary (json): "
    ctl = Controller()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        ctl.spin_until(lambda: len(ctl.arrivals) > 100, 30.0)  # the graph is up
        n0 = len(ctl.ages)
        ctl.spin_for(seconds)
        ages = np.array(ctl.ages[n0:])
        gap = float(np.max(np.diff(ctl.arrivals[n0:]))) if len(ctl.arrivals) > n0 + 1 else 0
    finally:
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C
        out, _ = proc.communicate(timeout=30)
        ctl.close()
    line = next((ln for ln in out.splitlines() if marker in ln), None)
    if line is None:
        raise SystemExit(f"{design}: no summary in the node's output:\n{out}")
    s = json.loads(line.split(marker, 1)[1])
    s["state_age"] = {"median": float(np.median(ages)), "p99": float(np.percentile(ages, 99))}
    s["largest_state_gap"] = gap
    s["stalled"] = bool(re.search("held the GIL", out)) or stall
    return s


def report(design: str, stall: bool, s: dict) -> None:
    p, st, ca, sa = s["period"], s["step"], s.get("command_age", {}), s["state_age"]
    label = f"{design}{', 200 ms GIL stall of the ROS thread' if stall else ''}"
    print(f"  {label}: {s['cycles']} cycles")
    print(f"    period: median {p['median'] * 1e3:.3f} ms, p99 {p['p99'] * 1e3:.3f} ms, "
          f"max {p['max'] * 1e3:.1f} ms; {s['late_cycles']} late (> 1.5 ms), "
          f"{s['overruns']} overruns")
    print(f"    step: median {st['median'] * 1e6:.0f} µs, p99 {st['p99'] * 1e6:.0f} µs; "
          f"command age when taken: median {ca.get('median', float('nan')) * 1e6:.0f} µs, "
          f"p99 {ca.get('p99', float('nan')) * 1e6:.0f} µs; state age at the controller: "
          f"median {sa['median'] * 1e6:.0f} µs, p99 {sa['p99'] * 1e6:.0f} µs; largest gap "
          f"between states there {s['largest_state_gap'] * 1e3:.1f} ms")


# -- 3. jitter, overruns and latency, with and without SCHED_FIFO ------------------------------
AIM_P99_JITTER = 100e-6  # s, with SCHED_FIFO on this machine
AIM_OVERRUNS = 0  # per 10,000 cycles, with SCHED_FIFO
RECORD_FIELDS = ("seq", "t", "period", "step_time", "stamp_ns", "cmd_stamp_ns", "tick_time")


def set_fifo(priority: int) -> str | None:
    """SCHED_FIFO `priority` (0: the normal scheduler) for every thread of this process;
    None, or why it was refused."""
    from kinova_torque_ctrl.system.realtime import thread_ids

    policy = os.SCHED_FIFO if priority else os.SCHED_OTHER
    try:
        for tid in thread_ids():
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
    except OSError as exc:
        return str(exc)
    return None


def bare_loop_main(seconds: float, priority: int, out: str) -> int:
    """`--bare-loop`: a 1 kHz `Deadlines` loop that only sleeps (the cyclic process's loop
    without the bridge, the pipes or ROS), at `priority`; its cycle starts into `out`."""
    import gc

    refused = set_fifo(priority) if priority else None
    gc.disable()
    period = 1e-3
    t0 = time.monotonic()
    deadlines = Deadlines(period, t0)
    n = int(seconds / period) + 1
    starts = np.empty(n)
    overruns = 0
    for i in range(n):
        starts[i] = time.monotonic()
        deadlines.advance()
        if not deadlines.sleep():
            overruns += 1
    np.savez(out, t=starts, overruns=overruns, refused=refused or "")
    return 0


def recording_node_main(argv: list[str]) -> int:
    """`--recording-node OUT`: the kortex_bridge node as it is, keeping the timing fields of
    every state record it reads from its cyclic process (it publishes only the newest of a
    batch) and saving them into OUT at exit."""
    from kinova_torque_ctrl.nodes import kortex_bridge as kb

    i = argv.index("--recording-node")
    out = argv[i + 1]
    argv = argv[:i] + argv[i + 2:]
    kept: list[np.ndarray] = []
    on_states = kb.KortexBridgeNode._on_states

    def keep(self, records: np.ndarray) -> None:
        kept.append(records[list(RECORD_FIELDS)].copy())
        on_states(self, records)

    kb.KortexBridgeNode._on_states = keep
    code = kb.main(argv)
    if kept:
        np.save(out, np.concatenate(kept))
    return code


def jitter_figures(starts: np.ndarray) -> dict:
    """Period jitter |period − 1 ms| of consecutive cycle starts (s)."""
    jit = np.abs(np.diff(starts) - 1e-3)
    return {"median": float(np.median(jit)), "p99": float(np.percentile(jit, 99)),
            "worst": float(jit.max()), "n": len(jit)}


def run_bare(seconds: float, priority: int) -> dict:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "bare.npz")
        subprocess.run([sys.executable, os.path.abspath(__file__), "--bare-loop",
                        str(seconds), str(priority), out], check=True, timeout=seconds + 60)
        z = np.load(out)
        r = jitter_figures(z["t"])
        r["overruns"] = int(z["overruns"])
        r["cycles"] = len(z["t"])
        r["refused"] = str(z["refused"])
    return r


#: Part 3's arms behind the node: the emulated arm in the cyclic process itself, or
#: `KortexApiArm` on the kortex_api stand-in (test/kortex/kortex_api_standin, served in the
#: cyclic process from the environment: kortex_api/_from_env.py) answering at once, or with
#: a Refresh round trip of 250-600 µs and a 1 % tail to 2.5 ms (its `Latency`), the reply
#: carrying the state sampled on the way: what a Gen3 over its UDP link does.
ARMS = {
    "emulated": "the emulated arm (EmulatedKortexArm in the cyclic process)",
    "standin": "KortexApiArm on the kortex_api stand-in, replies at once",
    "latency": "KortexApiArm on the kortex_api stand-in, Refresh latency 250-600 µs + 1 % "
               "tail to 2.5 ms",
}
STANDIN = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "test",
                       "kortex", "kortex_api_standin")


def arm_setup(arm: str, env: dict[str, str], journal: str) -> list[str]:
    """The node's parameters for `arm` (ARMS); the stand-in's switches go into `env`, its
    journal to `journal`."""
    if arm == "emulated":
        return ["-p", "emulated:=true"]
    env["PYTHONPATH"] = os.pathsep.join(
        [os.path.normpath(STANDIN), *filter(None, [env.get("PYTHONPATH")])])
    env["KORTEX_STANDIN_SERVE"] = json.dumps({"latency": {}} if arm == "latency" else {})
    env["KORTEX_STANDIN_JOURNAL"] = journal
    return ["-p", "ip:=127.0.0.1"]


def standin_exit(journal: str) -> dict | None:
    """The stand-in's last journal line (kortex_api/_from_env.py), or None."""
    if not os.path.exists(journal):
        return None
    with open(journal) as f:
        lines = [json.loads(x) for x in f if x.strip()]
    return next((x["exit"] for x in reversed(lines) if "exit" in x), None)


def run_cycle(seconds: float, priority: int, arm: str = "emulated",
              single_loop: bool = False) -> dict:
    """The node (`arm`, its cyclic process at priority + 1) and the answering node in
    this process at `priority`, `seconds` s of steady state; `single_loop`: the node's
    cyclic process runs the controller (the answering node only observes)."""
    import gc
    import tempfile

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=str(DOMAIN), PYTHONUNBUFFERED="1")
    env.pop("KTC_KORTEX_TEST_STALL", None)
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "records.npy")
        journal = os.path.join(d, "standin.jsonl")
        cmd = [sys.executable, os.path.abspath(__file__), "--recording-node", out,
               "--ros-args", *arm_setup(arm, env, journal), "-p", f"rt_priority:={priority}",
               "-p", f"single_loop:={'true' if single_loop else 'false'}"]
        ctl = Controller(answer=not single_loop)
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        refused = None
        try:
            ctl.spin_until(lambda: len(ctl.arrivals) > 100, 30.0)  # the graph is up
            if priority:
                refused = set_fifo(priority)
            gc.disable()
            n0 = len(ctl.ages)
            t_begin = time.monotonic()
            ctl.spin_for(seconds)
            t_end = time.monotonic()
        finally:
            gc.enable()
            if priority:
                set_fifo(0)  # this process back to the normal scheduler
            os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C
            text, _ = proc.communicate(timeout=30)
            ctl.close()
        marker = "cyclic process summary (json): "
        line = next((ln for ln in text.splitlines() if marker in ln), None)
        if line is None or not os.path.exists(out):
            raise SystemExit(f"jitter run: no summary or records from the node:\n{text}")
        s = json.loads(line.split(marker, 1)[1])
        rec = np.load(out)
        standin = standin_exit(journal)
    rec = rec[(rec["seq"] > 1) & (rec["t"] >= t_begin) & (rec["t"] <= t_end)]
    rec = rec[np.argsort(rec["seq"])]
    if len(rec) < 2:
        raise SystemExit(f"jitter run: no cycles in the measured window:\n{text}")
    r = jitter_figures(rec["t"])
    step = rec["step_time"]
    r["step"] = {"median": float(np.median(step)), "p99": float(np.percentile(step, 99)),
                 "over_period": int(np.count_nonzero(step > 1e-3))}
    tick = rec["tick_time"][rec["tick_time"] > 0]
    r["tick"] = ({"median": float(np.median(tick)), "p99": float(np.percentile(tick, 99))}
                 if tick.size else None)
    r["standin"] = standin
    r["cycles"] = int(s["cycles"])
    r["overruns"] = int(s["overruns"])
    r["late_cycles"] = int(s["late_cycles"])
    r["watchdog_trips"] = int(s.get("watchdog_trips", 0))
    r["missing"] = int(rec["seq"][-1] - rec["seq"][0] + 1 - len(rec))  # records not read
    r["realtime"] = [f"node: {ln.split('real-time: ', 1)[1]}" for ln in text.splitlines()
                     if "real-time: " in ln]
    child = re.search(r"in the cyclic process \(pid \d+, ([^)]*)\)", text)
    if child:
        r["realtime"].append(f"cyclic process: {child.group(1)}")
    r["refused"] = [ln for ln in text.splitlines() if "refused" in ln]
    if refused:
        r["refused"].append(f"answering node: {refused}")
    # State -> command: the first cycle that took each state's answer.
    offset = time.time() - time.monotonic()  # CLOCK_REALTIME stamps -> monotonic
    stamps, cmds = rec["stamp_ns"], rec["cmd_stamp_ns"]
    values, first = np.unique(cmds, return_index=True)
    k = np.searchsorted(stamps, values)
    ok = (values > 0) & (k < len(stamps))
    ok[ok] &= stamps[k[ok]] == values[ok]
    j, k = first[ok], k[ok]
    r["latency_cycles"] = np.bincount(np.minimum(rec["seq"][j] - rec["seq"][k], 5),
                                      minlength=6).tolist()
    r["answered"] = len(k)
    r["states"] = len(rec)
    lat = rec["t"][j] - (stamps[k] * 1e-9 - offset)
    r["latency"] = {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99))}
    ages = np.array(ctl.ages[n0:])
    r["state_age"] = {"median": float(np.median(ages)), "p99": float(np.percentile(ages, 99))}
    return r


def versus(value: float, base: float) -> str:
    return f"{value / base:.1f}x the baseline" if base > 0 else "baseline 0"


def aim(name: str, value: float, limit: float, unit: str, scale: float) -> str:
    gap = limit - value
    if gap >= 0:
        how = (f"met by {gap * scale:.0f} {unit}"
               + (f" ({gap / limit:.0%} under)" if limit > 0 else ""))
    else:
        how = (f"missed by {-gap * scale:.0f} {unit}"
               + (f" ({-gap / limit:.0%} over)" if limit > 0 else ""))
    return f"    aim {name} ≤ {limit * scale:g} {unit}: {value * scale:.0f} {unit}, {how}"


def report_jitter(label: str, cyc: dict, bare: dict) -> None:
    us = 1e6
    per10k = cyc["overruns"] / max(cyc["cycles"], 1) * 1e4
    bare10k = bare["overruns"] / max(bare["cycles"], 1) * 1e4
    print(f"  {label}: {cyc['n']} periods measured ({cyc['cycles']} cycles in the run)"
          + (f"; {', '.join(cyc['realtime'])}" if cyc["realtime"] else ""))
    for line in cyc["refused"] + ([f"bare loop: {bare['refused']}"] if bare["refused"] else []):
        print(f"    REFUSED: {line}")
    print(f"    period jitter |T − 1 ms|: median {cyc['median'] * us:5.1f} µs, p99 "
          f"{cyc['p99'] * us:6.1f} µs, worst {cyc['worst'] * us:7.1f} µs "
          f"(bare 1 kHz sleep loop: {bare['median'] * us:5.1f} / {bare['p99'] * us:6.1f} / "
          f"{bare['worst'] * us:7.1f} µs; p99 {versus(cyc['p99'], bare['p99'])})")
    print(f"    overruns: {per10k:.1f} per 10,000 cycles ({cyc['overruns']} in the cyclic "
          f"process's {cyc['cycles']}, start-up included; bare loop {bare10k:.1f}); "
          f"{cyc['late_cycles']} cycles > 1.5 ms, "
          f"{cyc['watchdog_trips']} watchdog trips, {cyc['missing']} state records not read")
    st = cyc["step"]
    print(f"    step (bridge + arm, in the cyclic process): median "
          f"{st['median'] * us:.0f} µs, p99 {st['p99'] * us:.0f} µs; {st['over_period']} of "
          f"{cyc['n']} steps alone longer than the 1 ms period")
    if cyc.get("tick"):
        print(f"    of the step, the single loop's controller (task QP + inner loop): median "
              f"{cyc['tick']['median'] * us:.0f} µs, p99 {cyc['tick']['p99'] * us:.0f} µs")
    sd = cyc.get("standin")
    if sd and sd.get("refresh_work_us"):
        work = sd["refresh_work_us"]
        lat = sd.get("latency_us")
        print(f"    of the step, the stand-in's arm in this process (a real arm's own work): "
              f"median {work[0]:.0f} µs, p99 {work[1]:.0f} µs"
              + (f"; Refresh latency drawn: median {lat[0]:.0f} µs, p99 {lat[1]:.0f} µs"
                 if lat else ""))
    lc = cyc["latency_cycles"]
    share = ", ".join(f"{n if n < 5 else '≥5'}: {c / max(cyc['answered'], 1):.1%}"
                      for n, c in enumerate(lc) if c)
    print(f"    state→command through the graph: command age when the cycle takes it median "
          f"{cyc['latency']['median'] * us:.0f} µs, p99 {cyc['latency']['p99'] * us:.0f} µs "
          f"(state age at the answering node: median {cyc['state_age']['median'] * us:.0f} "
          f"µs, p99 {cyc['state_age']['p99'] * us:.0f} µs); cycles from the state to the "
          f"cycle applying its answer: {share}; "
          f"{cyc['states'] - cyc['answered']} of {cyc['states']} states never answered")


def bench_jitter(seconds: float, priority: int, arm: str = "emulated",
                 single_loop: bool = False) -> dict:
    print(f"3. the cyclic exchange at 1 kHz against {ARMS[arm]}"
          f"{', single loop (the controller in the cyclic process)' if single_loop else ''}, "
          f"{seconds:g} s per "
          f"configuration, load average {os.getloadavg()[0]:.2f} "
          f"{os.getloadavg()[1]:.2f} on {os.cpu_count()} CPUs; baseline: a bare 1 kHz "
          "sleep loop at the same scheduling")
    results = {}
    for prio in (0, priority):
        label = (f"SCHED_FIFO (node {prio}, cyclic process {min(99, prio + 1)}, answering "
                 f"node {prio})" if prio else "normal scheduler")
        bare = run_bare(seconds, min(99, prio + 1) if prio else 0)
        cyc = run_cycle(seconds, prio, arm, single_loop)
        report_jitter(label, cyc, bare)
        results[prio] = (cyc, bare)
    if priority:
        cyc, _ = results[priority]
        per10k = cyc["overruns"] / max(cyc["cycles"], 1) * 1e4
        print(f"  against the aim, with SCHED_FIFO (load average now "
              f"{os.getloadavg()[0]:.2f}):")
        print(aim("p99 period jitter", cyc["p99"], AIM_P99_JITTER, "µs", 1e6))
        ok = per10k <= AIM_OVERRUNS
        print(f"    aim overruns ≤ {AIM_OVERRUNS} per 10,000: {per10k:.1f}, "
              + ("met" if ok else f"missed by {per10k - AIM_OVERRUNS:.1f} per 10,000"))
        normal, _ = results[0]
        print(f"    SCHED_FIFO against the normal scheduler: p99 jitter "
              f"{normal['p99'] * 1e6:.0f} → {cyc['p99'] * 1e6:.0f} µs, worst "
              f"{normal['worst'] * 1e6:.0f} → {cyc['worst'] * 1e6:.0f} µs, overruns "
              f"{normal['overruns'] / max(normal['cycles'], 1) * 1e4:.1f} → {per10k:.1f} "
              "per 10,000")
    return results


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--seconds", type=float, default=8.0,
                    help="s per run of part 2 (the designs)")
    ap.add_argument("--jitter-seconds", type=float, default=20.0,
                    help="s per configuration of part 3 (jitter, overruns, latency)")
    ap.add_argument("--rt-priority", type=int, default=80,
                    help="part 3's SCHED_FIFO priority of the node (its cyclic process: +1)")
    ap.add_argument("--parts", default="core,designs,jitter")
    ap.add_argument("--core-only", action="store_true")
    ap.add_argument("--designs", default="process,thread")
    ap.add_argument("--arms", default="emulated",
                    help="part 3's arms, comma-separated: " + ", ".join(ARMS))
    ap.add_argument("--shapes", default="separate",
                    help="part 3's graph shapes, comma-separated: separate (the nodes over "
                         "DDS), single (the single loop)")
    args = ap.parse_args()
    if not 1 <= args.rt_priority <= 98:
        ap.error("--rt-priority: 1..98")
    parts = {"core"} if args.core_only else set(args.parts.split(","))
    if "core" in parts:
        bench_core(args.cycles)
    if "designs" in parts:
        print(f"2. the 1 kHz cycle on the graph, {args.seconds:g} s each, load average "
              f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
        for design in args.designs.split(","):
            for stall in (False, True):
                report(design, stall, run_graph(design, args.seconds, stall))
    arms = args.arms.split(",")
    if not set(arms) <= set(ARMS):
        ap.error(f"--arms: of {', '.join(ARMS)}, not {args.arms}")
    shapes = args.shapes.split(",")
    if not set(shapes) <= {"separate", "single"}:
        ap.error(f"--shapes: of separate, single, not {args.shapes}")
    if "jitter" in parts:
        for arm in arms:
            for shape in shapes:
                bench_jitter(args.jitter_seconds, args.rt_priority, arm, shape == "single")


if __name__ == "__main__":
    if "--old-node" in sys.argv:
        raise SystemExit(old_node_main([a for a in sys.argv if a != "--old-node"]))
    if "--recording-node" in sys.argv:
        raise SystemExit(recording_node_main(sys.argv))
    if len(sys.argv) == 5 and sys.argv[1] == "--bare-loop":
        raise SystemExit(bare_loop_main(float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]))
    main()
