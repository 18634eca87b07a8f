"""inner_loop: the switchable ID / PF / ET torque loop (a `control.InnerLoop`) on the graph.

Takes /joint_states and /commanded_acceleration; publishes /effort_command (stamp = the
state's), its /effort_controller/commands mirror (`publish_float64_array`),
/inner_loop/external_joint_torques (u_r), inner_loop/external_wrench (F̂ from u_r, every
`wrench_decimation`-th tick: `model.tool_wrench`) and /inner_loop/diagnostics
(`m.DIAGNOSTICS_LAYOUT`: the state's stamp, then the tick's power logging). The previous
applied torque is the joint state's effort field. A joint state older than `max_state_age`
(s of this node's clock) is not answered, nor is one of another session than the one this
node follows (`identity.StateSource`: its bridge's; another bridge's, a replay's or a stale
process's states are ignored and counted).

How a state is paired with a q̈c depends on `stepping`:
- lockstep: the command answers a state once the q̈c stamped with that very state is there
  (deterministic: the graph's run equals the headless one);
- realtime: every state is answered at once with the latest q̈c (a zero-order hold of the
  outer loop), so the critical path is one hop each way; a q̈c older than
  `max_acceleration_age` gives the safe command. Its age is in the diagnostics.

`compensator`, `pf.k_mass`, `pf.k_identity`, `et.lambda`, `max_state_age` and
`max_acceleration_age` can be set while running (`ros2 param set /inner_loop compensator
ET`, or `ktc switch ET`); a bad value is refused with a reason and changes nothing.
Messages are taken and published as CDR bytes (`wire`): no Python message objects per tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from typing import Any

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from ..control import InnerLoop
from ..control.config import InnerLoopConfig
from ..control.inner_loop import PreparedTick
from ..core.fields import ConfigError
from ..core.gen3 import NV
from ..core.params_file import flatten, unflatten
from ..interfaces import messages as m
from ..interfaces import wire
from ..model import Dynamics, RobotModel
from ..model.config import ModelConfig
from ..model.tool_wrench import external_wrench
from ..system.config import GraphConfig
from .common import (
    RELIABLE_STREAM_QOS,
    STREAM_QOS,
    GraphNode,
    Throttled,
    declare_params,
    inner_loop_specs,
    python_value,
    quiet_logger,
    spin,
)
from .graph_guard import GraphGuard
from .identity import StateSource, Verdict, restart_text

SOURCE = "inner_loop parameters"
_NO_ACC = np.full(NV, np.nan)  # no q̈c yet: the loop gives the safe command


class InnerLoopNode(GraphNode):
    def __init__(self, linked: bool = False, host: Collection[str] = (), ticks: bool = True,
                 **node_options: Any) -> None:
        """`node_options` go to rclpy's Node (e.g. `context=`). `linked`: the single loop
        (`nodes.single_loop`) hands this node each state and q̈c by direct calls
        (`take_state`, `take_acceleration`) and takes each command from `on_command`; the
        node takes neither topic then (a state handed over is of this very cycle: its age
        is not checked), and publishes everything as before (for observers). `host`: the
        parameter names of the bridge whose process it shares (`declare_params`). `ticks`
        False: another process runs its loop (the Kortex single loop's face), so it loads no
        compiled tick."""
        super().__init__("inner_loop", **node_options)
        self.linked = linked
        p = declare_params(self, inner_loop_specs(), host)
        self.params = flatten(p)  # what a run-time set is checked against
        # The only torque loop of the domain, fed by one bridge and one QP (else: exit 4).
        # Topic names relative (`m.relative`): resolved in this node's namespace.
        self.guard = GraphGuard(self, publishes=map(m.relative, (
            m.EFFORT_COMMAND, m.EFFORT_CONTROLLER_COMMANDS, m.EXTERNAL_TORQUES, m.DIAGNOSTICS)),
                                takes=map(m.relative, (m.JOINT_STATES, m.COMMANDED_ACCELERATION)))
        self.guard.require()
        self.source = StateSource(self.guard, m.relative(m.JOINT_STATES))
        graph = GraphConfig.from_dict(p, SOURCE)
        self.dt = 1.0 / graph.rate_hz
        config = InnerLoopConfig.from_dict(p, SOURCE, dt=self.dt)
        model = RobotModel.from_config(ModelConfig.from_dict(p["model"], SOURCE))
        self.realtime = graph.stepping == "realtime"
        self.loop = InnerLoop(config, model.limits.effort, model, dt=self.dt,
                              compiled=ticks and graph.tick == "compiled")
        self.max_age_ns = round(config.max_state_age * 1e9)
        self.max_ahead_ns = round(config.max_acceleration_age * 1e9)
        self.state: wire.JointStateData | None = None
        self.acc: np.ndarray | None = None
        self.acc_ns = -1
        self.answered_ns = -1
        self.last_cmd: bytes | None = None
        self.last_tau = np.zeros(NV)
        #: The single loop: the model terms of the next state handed over, computed by the
        #: task QP's node with the same model (None: this node's own pass).
        self.given_dynamics: Dynamics | None = None
        #: The single loop's link (`linked`): called with each command before it is published.
        self.on_command: Callable[[int, np.ndarray], None] | None = None
        #: The Kortex single loop's link: called with this node's section (nested) after
        #: each accepted run-time set.
        self.on_config: Callable[[dict], object] | None = None
        self.too_old = 0
        self.invalid = 0
        self.stale = 0
        self.restarts = 0
        self.recoveries_seen = 0
        log = self.get_logger()
        self.warn_invalid = Throttled(log, "error")
        self.warn_old = Throttled(log, "warning")
        self.warn_shape = Throttled(log, "error")
        self.warn_effort = Throttled(log, "warning", period=5.0)
        self.warn_fallback = Throttled(log, "warning")
        self.warn_stale = Throttled(log, "warning")
        self.warn_recovery = Throttled(log, "warning")
        self.warn_foreign = Throttled(log, "warning")
        self.prepared: tuple[int, PreparedTick] | None = None  # lockstep: awaits its q̈c
        self.effort_enc = wire.JointStateEncoder(("effort",))
        self.array_enc = wire.Float64ArrayEncoder(NV)
        self.diag_enc = wire.Float64ArrayEncoder(m.DIAGNOSTICS_SIZE, m.DIAGNOSTICS_LAYOUT)
        # The external wrench at the tool from u_r (`model.tool_wrench`), every
        # `wrench_decimation`-th tick, through the J of the tick's own model pass (`prepare`).
        self.model = model
        self.wrench_every = config.wrench_decimation
        self.wrench_enc = wire.WrenchStampedEncoder(m.FRAME)
        self.wrench_pub = (self.create_publisher(WrenchStamped, m.EXTERNAL_WRENCH, STREAM_QOS)
                           if self.wrench_every else None)
        self.jacobian: tuple[int, np.ndarray] | None = None  # (stamp ns, J) of the last state
        self.finished = 0
        self.effort_pub = self.create_publisher(JointState, m.relative(m.EFFORT_COMMAND),
                                                STREAM_QOS)
        self.array_pub = (self.create_publisher(
            Float64MultiArray, m.relative(m.EFFORT_CONTROLLER_COMMANDS),
            RELIABLE_STREAM_QOS if config.effort_controller_reliability == "reliable"
            else STREAM_QOS) if config.publish_float64_array else None)
        self.ext_pub = self.create_publisher(JointState, m.relative(m.EXTERNAL_TORQUES),
                                             STREAM_QOS)
        self.diag_pub = self.create_publisher(Float64MultiArray, m.relative(m.DIAGNOSTICS),
                                              STREAM_QOS)
        if not linked:
            self.create_subscription(JointState, m.relative(m.JOINT_STATES), self.on_state,
                                     STREAM_QOS, raw=True)
            self.create_subscription(JointTrajectory, m.relative(m.COMMANDED_ACCELERATION),
                                     self.on_acc, STREAM_QOS, raw=True)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.guard.start()
        self.get_logger().info(f"compensator {self.loop.active}, "
                               f"{'real time' if self.realtime else 'lockstep'} pairing")

    # -- parameters ----------------------------------------------------------------------------
    def on_set_parameters(self, params) -> SetParametersResult:
        """A run-time set: the node's parameters with the new values are checked as the params
        file is (`InnerLoopConfig.from_dict`, the gains at this loop's rate); all apply, or
        nothing changes and the reason goes back. Parameters that may not change while
        running are read-only (rclpy refuses them before this)."""
        values = {p.name: python_value(p.value) for p in params}
        try:
            config = InnerLoopConfig.from_dict(unflatten({**self.params, **values}), SOURCE,
                                               dt=self.dt)
        except (ConfigError, ValueError, TypeError) as exc:
            self.get_logger().warning(f"parameter refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        before = self.loop.active
        switched = self.loop.reconfigure(config)
        self.params.update(values)
        self.max_age_ns = round(config.max_state_age * 1e9)
        self.max_ahead_ns = round(config.max_acceleration_age * 1e9)
        if self.on_config is not None:  # the Kortex single loop: its cyclic process's loop
            self.on_config({"inner_loop": unflatten(self.params)})
        if switched is not None:
            t = (self.state.stamp_ns if self.state is not None else max(self.answered_ns, 0)
                 ) * 1e-9
            self.get_logger().info(f"switching {before} -> {switched} at the next tick "
                                   f"(t = {t:.3f} s)")
        return SetParametersResult(successful=True)

    # -- the tick ------------------------------------------------------------------------------
    # A state is prepared as it arrives (`InnerLoop.prepare`: model terms, residual, every
    # loop's feedback) and finished with its q̈c: in lockstep when the q̈c stamped with it
    # arrives (the QP solves meanwhile, on the other core), in real time at once.
    def on_state(self, data: bytes) -> None:
        try:
            st = wire.decode_joint_state(data)
        except wire.WireError as exc:
            return self._refuse(f"/joint_states: {exc}")
        self.take_state(st)

    def take_state(self, st: wire.JointStateData) -> None:
        """One joint state: prepared, and answered at once or once its q̈c is there."""
        t_ns = st.stamp_ns
        verdict = self.source.admit(st.frame_id)
        if verdict is Verdict.FOREIGN:
            self.warn_foreign(self.source.foreign_text(st.frame_id, t_ns))
            return
        if verdict is Verdict.NEW:
            self.restart(t_ns, st.frame_id)
        elif t_ns < self.answered_ns - m.RESTART_GAP_NS and self.source.restart_allowed():
            self.restart(t_ns)
        elif t_ns <= self.answered_ns:
            if t_ns == self.answered_ns:  # re-sent: our answer was lost, send it again
                if self.last_cmd is not None:
                    if self.on_command is not None:
                        self.on_command(t_ns, self.last_tau)
                    self.effort_pub.publish(self.last_cmd)
            else:  # out of order: a stale state never reaches the motors
                self.stale += 1
                self.warn_stale(f"joint state at t = {t_ns * 1e-9:.3f} s, after one at "
                                f"{self.answered_ns * 1e-9:.3f} s: ignored ({self.stale} so far)")
            return
        if self.prepared is not None and self.prepared[0] == t_ns:
            return  # re-sent before we could answer: prepared already, waiting for its q̈c
        self.state = st
        prepared = self.prepare(st)
        if prepared is None:
            return
        if self.realtime or self.acc_ns == t_ns:
            self.prepared = None
            self.finish(t_ns, prepared)
        else:
            self.prepared = (t_ns, prepared)

    def on_acc(self, data: bytes) -> None:
        try:
            a = wire.decode_joint_trajectory(data)
        except wire.WireError as exc:
            return self._refuse(f"/commanded_acceleration: {exc}")
        if a.accelerations.size == 0:
            return
        self.take_acceleration(a.stamp_ns, a.accelerations)

    def take_acceleration(self, stamp_ns: int, qdd_c: np.ndarray) -> None:
        """A q̈c (7,) rad/s² answering the state stamped `stamp_ns`."""
        if self.state is not None and stamp_ns > self.state.stamp_ns + self.max_ahead_ns:
            # Far ahead of our latest state: it answers a state of a run before the plant's
            # restart. One a tick or two ahead is the QP's answer to a state that reached it
            # before us: kept, it is the q̈c of our next state (dropping it cost a real-time
            # tick its fresh q̈c one time in five, and a lockstep tick a re-send).
            return
        self.acc, self.acc_ns = qdd_c, stamp_ns
        if not self.realtime and self.prepared is not None \
                and self.prepared[0] == stamp_ns:
            t_ns, prepared = self.prepared
            self.prepared = None
            self.finish(t_ns, prepared)

    def restart(self, t_ns: int, session: bytes | None = None) -> None:
        """The plant (the bridge) restarted: a new session of our bridge (`identity`), or
        the followed replay's stamps went back. Everything that integrates starts again; the
        q̈c of the old run is forgotten."""
        self.get_logger().warning(
            f"{restart_text(self.answered_ns, t_ns, session)}: the plant restarted; the loop "
            "starts again (residual, PF, q̈c)")
        self.loop.restart()
        self.answered_ns = self.acc_ns = -1
        self.prepared = None
        self.acc = None
        self.last_cmd = None
        self.restarts += 1

    def _refuse(self, what: str) -> None:
        self.invalid += 1
        self.warn_invalid(f"not a valid message: {what} ({self.invalid} so far)")

    def prepare(self, st: wire.JointStateData) -> PreparedTick | None:
        """The state's part of its tick; None when it is not to be answered (too old, not 7
        joints)."""
        t_ns = st.stamp_ns
        age = 0 if self.linked else self.get_clock().now().nanoseconds - t_ns
        if age > self.max_age_ns:
            # Not marked answered: the same state sent again (lockstep re-sends it) is
            # answered once our clock has caught up (after a restart /clock may come late).
            self.too_old += 1
            hint = (" (the stamps look like sim time: run with -p use_sim_time:=true)"
                    if age > 1_000_000 * 1_000_000_000 else "")
            self.warn_old(f"joint state {age * 1e-6:.1f} ms old: not answered "
                          f"({self.too_old} so far){hint}")
            return None
        q, qd, tau_prev = st.arrays()
        if q.shape != (NV,) or qd.shape != (NV,):
            self.answered_ns = t_ns
            self.warn_shape(f"joint state without {NV} positions and velocities: ignored")
            return None
        if tau_prev.shape != (NV,):
            self.warn_effort("joint state without the applied torque (effort): the residual "
                             "uses our last command")
        dyn = self.given_dynamics  # the single loop: the task QP's pass on this very state
        self.given_dynamics = None
        if dyn is not None:
            self.jacobian = (t_ns, dyn.J)
        elif self.wrench_pub is not None and math.isfinite(q.sum() + qd.sum()):
            # The loop's model pass, made here so that the wrench estimate reuses its J.
            dyn = self.model.dynamics(q, qd)
            self.jacobian = (t_ns, dyn.J)
        return self.loop.prepare(q, qd, tau_prev, self.loop.elapsed(t_ns), dyn)

    def finish(self, t_ns: int, prepared: PreparedTick) -> None:
        self.answered_ns = t_ns
        acc = self.acc
        if acc is None or acc.shape != (NV,):
            acc, acc_age = _NO_ACC, 0.0  # -> safe command
        else:
            acc_age = max(t_ns - self.acc_ns, 0) * 1e-9
        out = self.loop.finish(prepared, acc, qdd_c_age=acc_age)
        # The command first: it is the bridge's critical path; the rest is for observers.
        self.last_tau = out.tau
        if self.on_command is not None:
            self.on_command(t_ns, out.tau)
        self.last_cmd = self.effort_enc.encode(t_ns, out.tau)
        self.effort_pub.publish(self.last_cmd)
        if out.fallback:
            self.warn_fallback(f"safe command: {out.reason}")
        if self.loop.recoveries != self.recoveries_seen:
            self.recoveries_seen = self.loop.recoveries
            self.warn_recovery(f"{self.loop.last_recovery} ({self.loop.recoveries} so far)")
        self.finished += 1
        wrench = None
        if self.wrench_pub is not None and self.finished % self.wrench_every == 0 \
                and self.jacobian is not None and self.jacobian[0] == t_ns:
            wrench = external_wrench(self.jacobian[1], out.u_r)
        self.publish_observed(t_ns, out.tau, out.u_r,
                              m.diagnostics_data(out, t_ns, bool(np.all(np.isfinite(acc)))),
                              wrench)

    def publish_command(self, t_ns: int, tau: np.ndarray, u_r: np.ndarray,
                        diagnostics: np.ndarray, wrench: np.ndarray | None) -> None:
        """A tick's answer to the state stamped `t_ns` on this node's topics: the command
        tau (7,) N m, then `publish_observed`. The Kortex single loop's face calls it with
        its cyclic process's answer (which that process has already sent)."""
        self.answered_ns = t_ns
        self.last_cmd = self.effort_enc.encode(t_ns, tau)
        self.effort_pub.publish(self.last_cmd)
        self.publish_observed(t_ns, tau, u_r, diagnostics, wrench)

    def publish_observed(self, t_ns: int, tau: np.ndarray, u_r: np.ndarray,
                         diagnostics: np.ndarray, wrench: np.ndarray | None) -> None:
        """What observers take of a tick: the command's Float64MultiArray mirror, u_r (7,)
        N m, the diagnostics' data (`m.DIAGNOSTICS_LAYOUT`) and the external wrench (6,)
        when there is one."""
        if self.array_pub is not None:
            self.array_pub.publish(self.array_enc.encode(tau))
        self.ext_pub.publish(self.effort_enc.encode(t_ns, u_r))
        self.diag_pub.publish(self.diag_enc.encode(diagnostics))
        if self.wrench_pub is not None and wrench is not None and math.isfinite(wrench.sum()):
            self.wrench_pub.publish(self.wrench_enc.encode(t_ns, wrench))

    def on_shutdown(self) -> None:
        if self.linked and self.loop.ticks == 0:  # the Kortex single loop's face
            quiet_logger(self).info(f"the ROS face of the cyclic process's loop: "
                                    f"{self.params.get('compensator')} last set")
            return
        quiet_logger(self).info(f"{self.loop.ticks} ticks, compensator {self.loop.active}, "
                                f"{self.too_old} joint states too old, {self.stale} out of "
                                f"order, {self.source.foreign} of another source, "
                                f"{self.invalid} invalid messages, {self.restarts} "
                                f"plant restarts, {self.loop.recoveries} loop recoveries")


def main(argv: list[str] | None = None) -> int:
    return spin(InnerLoopNode, argv)


if __name__ == "__main__":
    from .common import exit_process  # ends the process without finalisation

    exit_process(main())
