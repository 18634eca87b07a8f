"""inner_loop: the switchable ID / PF / ET torque loop (a `control.InnerLoop`) on the graph.

Keeps the latest /joint_states; when the /commanded_acceleration of the same stamp is there
too, publishes /effort_command (stamp = the state's), its /effort_controller/commands mirror
(`publish_float64_array`), /inner_loop/external_joint_torques (u_r) and
/inner_loop/diagnostics. The previous applied torque is the joint state's effort field. A
joint state older than `max_state_age` (s of this node's clock) is not answered.

`compensator`, `pf.k_mass`, `pf.k_identity`, `et.lambda` and `max_state_age` can be set
while running (`ros2 param set /inner_loop compensator ET`, or `ktc switch ET`); a bad value
is refused with a reason and changes nothing.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from .. import messages as m
from ..config import ConfigError, InnerLoopConfig, ModelConfig
from ..control import InnerLoop
from ..model import RobotModel
from .common import STREAM_QOS, GraphNode, declare_params, inner_loop_defaults, quiet_logger, spin

SOURCE = "inner_loop parameters"
GAINS = {"pf.k_mass": "k_mass", "pf.k_identity": "k_identity", "et.lambda": "et_lambda"}
FIXED = ("rate_hz", "switch_blend_time", "fallback_damping", "publish_float64_array",
         "model.rotor_inertia", "model.armature")


class InnerLoopNode(GraphNode):
    def __init__(self) -> None:
        super().__init__("inner_loop")
        p = declare_params(self, inner_loop_defaults())
        config = InnerLoopConfig.from_dict(p, SOURCE)
        model = RobotModel(armature=ModelConfig.from_dict(p["model"], SOURCE).model_armature)
        self.loop = InnerLoop(config, model.limits.effort, model)
        self.dt = 1.0 / float(p["rate_hz"])
        self.max_age_ns = round(config.max_state_age * 1e9)
        self.state: JointState | None = None
        self.state_ns = -1
        self.acc: np.ndarray | None = None
        self.acc_ns = -1
        self.answered_ns = -1
        self.prev_answered_ns = -1
        self.last_cmd: JointState | None = None
        self.too_old = 0
        self.effort_pub = self.create_publisher(JointState, m.EFFORT_COMMAND, STREAM_QOS)
        self.array_pub = (self.create_publisher(Float64MultiArray, m.EFFORT_CONTROLLER_COMMANDS,
                                                STREAM_QOS)
                          if p["publish_float64_array"] else None)
        self.ext_pub = self.create_publisher(JointState, m.EXTERNAL_TORQUES, STREAM_QOS)
        self.diag_pub = self.create_publisher(Float64MultiArray, m.DIAGNOSTICS, STREAM_QOS)
        self.create_subscription(JointState, m.JOINT_STATES, self.on_state, STREAM_QOS)
        self.create_subscription(JointTrajectory, m.COMMANDED_ACCELERATION, self.on_acc,
                                 STREAM_QOS)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.get_logger().info(f"compensator {self.loop.active}")

    # -- parameters ----------------------------------------------------------------------------
    def on_set_parameters(self, params) -> SetParametersResult:
        """Check every value first; apply only if all are fine (nothing changes otherwise)."""
        values = {p.name: p.value for p in params}
        try:
            for name in FIXED:
                if name in values:
                    raise ConfigError(f"{name}: cannot be changed while running")
            comp = (InnerLoop.check_compensator(values["compensator"])
                    if "compensator" in values else None)
            age = values.get("max_state_age")
            if age is not None and (isinstance(age, bool) or not isinstance(age, int | float)
                                    or not age > 0):
                raise ConfigError(f"max_state_age: must be a number > 0 s, got {age!r}")
            gains: dict[str, Any] = {}
            for name, key in GAINS.items():
                if name in values:
                    v = values[name]
                    v = list(v) if not isinstance(v, int | float | str | bool) else v
                    if isinstance(v, str | bool) or (
                            isinstance(v, list) and any(isinstance(x, bool) for x in v)):
                        raise ConfigError(f"{name}: expected numbers, got {v!r}")
                    gains[key] = v
            if gains:
                self.loop.set_gains(**gains)  # checks all, changes all or nothing
        except (ConfigError, ValueError, TypeError) as exc:
            self.get_logger().warning(f"parameter refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        if comp is not None and comp != self.loop.active:
            self.loop.switch(comp)
            self.get_logger().info(f"switching {self.loop.active} -> {comp} at the next tick "
                                   f"(t = {self.state_ns * 1e-9:.3f} s)")
        if age is not None:
            self.max_age_ns = round(float(age) * 1e9)
        return SetParametersResult(successful=True)

    # -- the tick ------------------------------------------------------------------------------
    def on_state(self, msg: JointState) -> None:
        t_ns = m.time_to_ns(msg.header.stamp)
        if t_ns <= self.answered_ns:  # re-sent: our answer was lost, send it again
            if t_ns == self.answered_ns and self.last_cmd is not None:
                self.effort_pub.publish(self.last_cmd)
            return
        self.state, self.state_ns = msg, t_ns
        self.try_answer()

    def on_acc(self, msg: JointTrajectory) -> None:
        if not msg.points:
            return
        self.acc = np.asarray(msg.points[0].accelerations)
        self.acc_ns = m.time_to_ns(msg.header.stamp)
        self.try_answer()

    def try_answer(self) -> None:
        if (self.state is None or self.acc is None or self.acc_ns != self.state_ns
                or self.state_ns <= self.answered_ns):
            return
        t_ns, st = self.state_ns, self.state
        self.answered_ns = t_ns
        age = self.get_clock().now().nanoseconds - t_ns
        if age > self.max_age_ns:
            self.too_old += 1
            hint = (" (the stamps look like sim time: run with -p use_sim_time:=true)"
                    if age > 1_000_000 * 1_000_000_000 else "")
            self.get_logger().warning(f"joint state {age * 1e-6:.1f} ms old: not answered "
                                      f"({self.too_old} so far){hint}",
                                      throttle_duration_sec=1.0)
            return
        q, qd, tau_prev = m.joint_arrays(st)
        if q.shape != (7,) or qd.shape != (7,):
            self.get_logger().error("joint state without 7 positions and velocities: ignored",
                                    throttle_duration_sec=1.0)
            return
        if tau_prev.shape != (7,):
            self.get_logger().warning("joint state without the applied torque (effort): the "
                                      "residual uses our last command", throttle_duration_sec=5.0)
        acc = self.acc if self.acc.shape == (7,) else np.full(7, np.nan)  # -> safe command
        out = self.loop.step(q, qd, acc, tau_prev, self.tick_dt(t_ns))
        if out.fallback:
            self.get_logger().warning(f"safe command: {out.reason}", throttle_duration_sec=1.0)
        self.last_cmd = m.joint_state(t_ns, effort=out.tau)
        self.effort_pub.publish(self.last_cmd)
        if self.array_pub is not None:
            self.array_pub.publish(m.float_array(out.tau))
        self.ext_pub.publish(m.joint_state(t_ns, effort=out.u_r))
        self.diag_pub.publish(m.diagnostics(out, bool(np.all(np.isfinite(acc)))))

    def tick_dt(self, t_ns: int) -> float:
        """The time since the last answered state (s): q̇c and the residual integrate over
        what really went by when states were dropped or late (real time), within 1 to 20
        nominal periods."""
        prev, self.prev_answered_ns = self.prev_answered_ns, t_ns
        if prev < 0:
            return self.dt
        return min(max((t_ns - prev) / 1e9, self.dt), 20 * self.dt)

    def on_shutdown(self) -> None:
        quiet_logger(self).info(f"{self.loop.ticks} ticks, compensator {self.loop.active}, "
                               f"{self.too_old} joint states too old")


def main(argv: list[str] | None = None) -> int:
    return spin(InnerLoopNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
