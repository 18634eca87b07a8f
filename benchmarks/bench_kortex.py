"""The Kortex bridge against the emulated arm: the core's cycle time, and the 1 kHz cycle's
period with the node running on the graph (prints only).

    .venv/bin/python benchmarks/bench_kortex.py [--cycles N] [--seconds S] [--core-only]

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
from kinova_torque_ctrl.hardware.bridge_core import BridgeConfig, KortexBridge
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
    bridge = KortexBridge(arm, SafeHold(model, 5.0), BridgeConfig(), log=lambda lv, msg: None)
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

    from kinova_torque_ctrl.hardware.cyclic_process import CycleStats
    from kinova_torque_ctrl.interfaces import messages as m
    from kinova_torque_ctrl.interfaces import wire
    from kinova_torque_ctrl.nodes.common import STREAM_QOS, GraphNode, spin

    stall_spec = os.environ.get("KTC_KORTEX_TEST_STALL", "")

    class OldNode(GraphNode):
        def __init__(self) -> None:
            super().__init__("kortex_bridge")
            model = RobotModel()
            self.bridge = KortexBridge(EmulatedKortexArm(MujocoPlant(PlantConfig())),
                                       SafeHold(model, 5.0), BridgeConfig(),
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
    (raw bytes, the lean executor), and keeps each state's age on arrival."""

    def __init__(self) -> None:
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
        pub = self.node.create_publisher(JointState, m.EFFORT_COMMAND, STREAM_QOS)
        self.ages: list[float] = []
        self.arrivals: list[float] = []

        def on_state(data: bytes) -> None:
            st = wire.decode_joint_state(data)
            self.ages.append((time.time_ns() - st.stamp_ns) * 1e-9)
            self.arrivals.append(time.monotonic())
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--core-only", action="store_true")
    ap.add_argument("--designs", default="process,thread")
    args = ap.parse_args()
    bench_core(args.cycles)
    if args.core_only:
        return
    print(f"2. the 1 kHz cycle on the graph, {args.seconds:g} s each, load average "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    for design in args.designs.split(","):
        for stall in (False, True):
            report(design, stall, run_graph(design, args.seconds, stall))


if __name__ == "__main__":
    if "--old-node" in sys.argv:
        raise SystemExit(old_node_main([a for a in sys.argv if a != "--old-node"]))
    main()
