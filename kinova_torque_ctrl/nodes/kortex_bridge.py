"""kortex_bridge: the real Gen3 (Kortex low-level torque servoing) on the graph.

A thin wrapper around `hardware.kortex_bridge.KortexBridge`: same topics as `sim_bridge`
(publishes /joint_states every cycle: rad, rad/s, effort = the torque sent, N m; takes
/effort_command; best-effort depth-1). The blocking cyclic exchange (Refresh takes 1–2 ms
from Python, says Kinova) runs in a thread of its own at `rate_hz`; the executor only
receives commands. Ctrl-C / SIGTERM -> the bridge's `shutdown()` (POSITION mode, single-level
servoing) and no traceback; a fault, a lost link or an exception ends torque control the
same way and the process exits 1.

    kortex_bridge --ros-args --params-file config/gen3_kortex.yaml -p ip:=192.168.1.10
    kortex_bridge --emulated        # or -p emulated:=true: the MuJoCo-emulated arm, no robot

Without Kinova's kortex_api wheel (and not emulated) it says how to install it and exits 1.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import numpy as np
import rclpy
from sensor_msgs.msg import JointState

from .. import messages as m
from ..config import InnerLoopConfig, ModelConfig
from ..control.safety import SafeHold
from ..hardware.kortex_bridge import (
    BridgeConfig,
    JointFeedback,
    KortexBridge,
)
from ..hardware.kortex_client import ConnectionConfig, KortexArm, KortexError
from ..model import JOINT_NAMES, RobotModel
from ..sim.plant_config import PlantConfig
from .common import STREAM_QOS, GraphNode, common_defaults, declare_params, spin

NODE = "kortex_bridge"
SOURCE = "kortex_bridge parameters"
EFFORT_SOURCES = ("commanded", "measured")


def kortex_bridge_defaults() -> dict:
    """Every parameter of the node, with the defaults of config/gen3_kortex.yaml."""
    c = ConnectionConfig()
    b = BridgeConfig()
    return {
        **common_defaults(),
        "emulated": False,
        "ip": c.ip,
        "username": c.username,
        "password": c.password,
        "tcp_port": c.tcp_port,
        "udp_port": c.udp_port,
        "session_inactivity_timeout_ms": c.session_inactivity_timeout_ms,
        "connection_inactivity_timeout_ms": c.connection_inactivity_timeout_ms,
        "effort_limit": list(b.effort_limit),
        "velocity_limit": list(b.velocity_limit),
        "watchdog_timeout": b.watchdog_timeout,
        "hold_damping": InnerLoopConfig.fallback_damping,  # the safe command's
        "reply_timeout": b.reply_timeout,
        "max_missed_replies": b.max_missed_replies,
        "measured_torque_sign": b.measured_torque_sign,
        "effort_source": "commanded",
        "duration": 0.0,
        "plant": PlantConfig().to_dict(),
    }


class KortexBridgeNode(GraphNode):
    def __init__(self, emulated: bool = False) -> None:
        super().__init__(NODE)
        p = declare_params(self, kortex_bridge_defaults())
        # After the context is shut down, /rosout is gone: log through a logger not bound to it.
        self.exit_log = rclpy.logging.get_logger(f"{NODE}.exit")
        self.emulated = emulated or bool(p["emulated"])
        config = BridgeConfig.from_dict(p, SOURCE)
        self.effort_source = str(p["effort_source"])
        if self.effort_source not in EFFORT_SOURCES:
            raise ValueError(f"{SOURCE}: effort_source: must be one of {list(EFFORT_SOURCES)}, "
                             f"got {self.effort_source!r}")
        self.duration = float(p["duration"])
        model = RobotModel(armature=ModelConfig.from_dict(p["model"], SOURCE).model_armature)
        hold = SafeHold(model, p["hold_damping"])
        arm: KortexArm
        if self.emulated:
            from ..hardware.emulated_arm import EmulatedKortexArm
            from ..sim.plant import MujocoPlant

            arm = EmulatedKortexArm(MujocoPlant(PlantConfig.from_dict(p["plant"],
                                                                     source=SOURCE)))
            where = "the emulated arm (MuJoCo)"
        else:
            from ..hardware.kortex_client import KortexApiArm

            conn = ConnectionConfig(
                ip=str(p["ip"]), username=str(p["username"]), password=str(p["password"]),
                tcp_port=int(p["tcp_port"]), udp_port=int(p["udp_port"]),
                session_inactivity_timeout_ms=int(p["session_inactivity_timeout_ms"]),
                connection_inactivity_timeout_ms=int(p["connection_inactivity_timeout_ms"]))
            arm = KortexApiArm(conn)  # KortexUnavailableError without Kinova's wheel
            where = f"the Gen3 at {conn.ip}"
        self.bridge = KortexBridge(arm, hold, config, log=self._bridge_log)
        self.exit_code = 0
        self._pending: np.ndarray | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.overruns = 0
        self.state_pub = self.create_publisher(JointState, m.JOINT_STATES, STREAM_QOS)
        self.create_subscription(JointState, m.EFFORT_COMMAND, self.on_command, STREAM_QOS)
        try:
            self._publish(self.bridge.start(time.monotonic()))
        except Exception:
            self.bridge.close()
            raise
        self.log.info(f"torque control of {where} at {config.rate_hz:.0f} Hz, watchdog "
                      f"{config.watchdog_timeout * 1e3:.1f} ms"
                      + (f", for {self.duration} s" if self.duration else ""))
        self.thread = threading.Thread(target=self._run, name="kortex_cyclic", daemon=True)
        self.thread.start()

    @property
    def log(self):
        return self.get_logger() if rclpy.ok() else self.exit_log

    def _bridge_log(self, level: str, msg: str) -> None:
        # One call site per severity: rclpy refuses a call site whose severity changes.
        log = self.log
        if level == "error":
            log.error(msg)
        elif level == "warning":
            log.warning(msg)
        else:
            log.info(msg)

    # -- ROS side --------------------------------------------------------------------------
    def on_command(self, msg: JointState) -> None:
        effort = np.asarray(msg.effort, dtype=float)
        names = list(msg.name)
        if names and names != list(JOINT_NAMES) and sorted(names) == sorted(JOINT_NAMES) \
                and len(effort) == len(names):
            effort = effort[[names.index(n) for n in JOINT_NAMES]]
        with self._lock:
            self._pending = effort  # a wrong length is refused (and counted) by the bridge

    def _publish(self, fb: JointFeedback) -> None:
        effort = fb.tau_command if self.effort_source == "commanded" else fb.tau_measured
        t_ns = self.get_clock().now().nanoseconds
        self.state_pub.publish(m.joint_state(t_ns, fb.q, fb.qd, effort))

    # -- the cyclic thread -----------------------------------------------------------------
    def _run(self) -> None:
        period = self.bridge.config.period
        start = next_t = time.monotonic()
        try:
            while not self._stop.is_set() and self.bridge.active:
                with self._lock:
                    tau, self._pending = self._pending, None
                now = time.monotonic()
                fb = self.bridge.step(tau, now)
                if not rclpy.ok():  # Ctrl-C / SIGTERM: leave position mode now, not later
                    self.bridge.shutdown("ROS shutdown (Ctrl-C / SIGTERM)")
                    break
                self._publish(fb)
                if self.duration and now - start >= self.duration:
                    self.log.info(f"duration {self.duration} s reached")
                    break
                # Absolute deadlines: a late wake-up shortens the next sleep, so the mean
                # rate stays at rate_hz; a long stall (> 5 periods) skips ahead instead of
                # bursting.
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    self.overruns += 1
                    if delay < -5 * period:
                        next_t = time.monotonic()
        except Exception as exc:
            # step() shuts the bridge down on its own errors, not on a failed publish:
            # shutdown() is idempotent, so leave torque mode here on every path.
            self.bridge.shutdown(f"cyclic thread: {exc!r}")
            if rclpy.ok():  # (a publish racing a Ctrl-C is no error)
                self.log.error(f"cyclic thread: {exc!r}")
                self.exit_code = 1
        finally:
            if not self._stop.is_set() and rclpy.ok():  # ended by itself: fault, link, duration
                if self.bridge.fault and not self.bridge.active:
                    self.exit_code = self.exit_code or 1
                self.bridge.shutdown(self.bridge.fault or "cyclic loop ended")
                rclpy.try_shutdown()

    def on_shutdown(self) -> None:
        self._stop.set()
        self.thread.join(timeout=1.0)
        self.bridge.close()
        self.log.info(f"{self.bridge.stats.summary()}, {self.overruns} overruns; "
                      f"stop: {self.bridge.stop_reason}")
        if self.bridge.fault:
            self.log.warning(f"fault: {self.bridge.fault}")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--emulated", action="store_true")
    ours, _ = parser.parse_known_args(rclpy.utilities.remove_ros_args(argv)[1:])
    try:
        return spin(lambda: KortexBridgeNode(emulated=ours.emulated), argv)
    except KortexError as exc:  # kortex_api missing, no connection, start refused
        print(f"{NODE}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
