"""sim_bridge: the MuJoCo plant on the graph (a `sim.stepper.Stepper`).

Publishes /joint_states (stamp = sim time; effort = the torque applied over the last step)
and /clock, and robot_description (the URDF, latched); takes /effort_command. Parameters:
the `sim_bridge` section of the params file
(`stepping`, `watchdog_timeout`, `dead_graph_timeout`, `hold_damping`, `duration`,
`stats_period`: the running figures logged that often, `plant.*`;
`wait_for_subscribers`, `start_delay`: the first state waits for that many /joint_states
subscribers, then that many seconds, so that a recorder sees the run from t = 0;
`single_loop`: the task_qp and inner_loop nodes in this process, called each cycle instead
of answering over DDS: `nodes.single_loop`).

One plant per namespace of a ROS domain (`graph_guard.GraphGuard`; the topics relative, so
`-r __ns:=/arm1` makes them /arm1/joint_states, ...: README "Two arms"): at start, before it
has any endpoint, the bridge refuses to run (one line naming the other nodes, exit 4) if the
domain has another publisher of /joint_states or /clock, two of /effort_command, or another
/sim_bridge (each as this node resolves the name), and checks once more before its first
state; while running it checks again every second: a newcomer refuses (exit 4) beside an
older publisher of its topics, and the older one runs on (its nodes ignore the newcomer's
states: `identity`), stopping (exit 4) only on a rival still there after 5 s, a second
command source, or a second /sim_bridge still there after 10 s. Every state carries the
bridge's session id in its header.frame_id (`identity.session_id`).

    sim_bridge --ros-args --params-file config/gen3_sim.yaml -p duration:=5.0
"""

from __future__ import annotations

import time
from typing import Protocol

import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..control.safety import SafeHold
from ..interfaces import messages as m
from ..interfaces import wire
from ..model import RobotModel
from ..model.config import ModelConfig
from ..sim.config import SimBridgeConfig
from ..sim.plant import MujocoPlant
from ..sim.plant_config import PlantConfig
from ..sim.stepper import Stepper
from .common import (
    LATCHED_QOS,
    STREAM_QOS,
    GraphNode,
    Throttled,
    declare_params,
    quiet_logger,
    sim_bridge_specs,
    single_loop_guests,
    spin,
)
from .graph_guard import GraphGuard
from .identity import session_id

SOURCE = "sim_bridge parameters"
WAIT_WARNING = 10.0  # s waiting for the graph's subscribers before saying so
#: The single loop in lockstep: the cycles run back to back for this long (s, wall) per
#: timer callback, then the executor serves the rest (parameter sets, /clock, the guard).
LINKED_BATCH_S = 0.005


class ControllerLink(Protocol):
    """The controller a single-loop bridge calls each cycle (`nodes.single_loop`)."""

    def cycle(self, state: wire.JointStateData) -> tuple[int, np.ndarray] | None:
        """The command (stamp ns, torque (7,) N m) answering `state`, if any."""
        ...


class SimBridgeNode(GraphNode):
    def __init__(self) -> None:
        super().__init__("sim_bridge")
        if self.get_parameter("use_sim_time").value:
            # This node makes the sim time: on its own /clock it would only take back every
            # message it sends (a take and a callback per tick). Stamps come from the plant.
            self.set_parameters([Parameter("use_sim_time", value=False)])
            self.get_logger().info("use_sim_time ignored: the bridge publishes /clock and "
                                   "runs on wall time")
        # Topic names relative (`m.relative`): resolved in this node's namespace; /clock as
        # remapped (`m.CLOCK_REMAP`: a namespaced graph's own clock).
        self.guard = GraphGuard(self, publishes=(m.relative(m.JOINT_STATES), m.CLOCK),
                                takes=(m.relative(m.EFFORT_COMMAND),))
        p = declare_params(self, sim_bridge_specs(), single_loop_guests(self))
        plant = MujocoPlant(PlantConfig.from_dict(p["plant"], source=SOURCE))
        model = RobotModel.from_config(ModelConfig.from_dict(p["model"], SOURCE))
        bp = SimBridgeConfig.from_dict(p, SOURCE)
        self.stepper = Stepper(plant, SafeHold(model, bp.hold_damping), bp.watchdog_timeout,
                               bp.stepping, bp.duration, log=self.get_logger().warning,
                               dead_graph_timeout=bp.dead_graph_timeout)
        self.lockstep = self.stepper.mode == "lockstep"
        self.single_loop = bp.single_loop
        self.link: ControllerLink | None = None  # set by `single_loop.SingleLoop`
        self.due = False  # single loop, lockstep: a stepped state not published yet
        self.wait_for_subscribers = bp.wait_for_subscribers
        self.start_delay = bp.start_delay
        # The running figures every stats_period s (wall), checked on the 1 kHz timer: a
        # soak reads them from the log while the run goes on (benchmarks/soak.py).
        self.stats_period = bp.stats_period
        self.next_stats = time.monotonic() + bp.stats_period
        self.ready_at: float | None = None
        self.exit_code = 0
        self.warn_invalid = Throttled(self.get_logger(), "error")
        self.clock_enc = wire.ClockEncoder()
        self.guard.require()  # alone in the domain, or exit 4 before any endpoint exists
        # Every state carries this process's session: the graph's nodes answer only it
        # (`identity`: a second bridge's or a replay's states are ignored).
        self.session = session_id(self.guard)
        self.state_enc = wire.JointStateEncoder(frame_id=self.session)
        self.session_bytes = self.session.encode("ascii")
        self.state_pub = self.create_publisher(JointState, m.relative(m.JOINT_STATES), STREAM_QOS)
        self.clock_pub = self.create_publisher(ClockMsg, m.CLOCK, STREAM_QOS)
        # The URDF for robot_state_publisher, RViz and Foxglove: latched, sent once.
        self.description_pub = self.create_publisher(String, m.ROBOT_DESCRIPTION, LATCHED_QOS)
        self.description_pub.publish(String(data=model.urdf.read_text()))
        if not self.single_loop:  # else the commands come by direct call (`link`)
            self.create_subscription(JointState, m.relative(m.EFFORT_COMMAND),
                                     self.on_command, STREAM_QOS, raw=True)
        # Wall-clock timer whatever use_sim_time says: this node makes the sim time. The
        # single loop in lockstep runs its cycles in batches, one as soon as the last ends.
        period = LINKED_BATCH_S / 50 if self.single_loop and self.lockstep else self.stepper.dt
        self.timer = self.create_timer(period, self.on_timer,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.guard.start()
        self.waiting_since = time.monotonic()
        self.wait_warned = False
        self.get_logger().info(
            f"{self.stepper.mode} at {1 / self.stepper.dt:.0f} Hz, watchdog "
            f"{self.stepper.watchdog.timeout * 1e3:.1f} ms, payload {plant.config.payload.mass} kg"
            + (f", for {self.stepper.duration} s" if self.stepper.duration else "")
            + (", single loop (task QP and inner loop in this process)"
               if self.single_loop else ""))
        if not self.single_loop:  # (its first state waits for the link: the first timer)
            self.publish()

    def publish(self) -> bool:
        """Send the state (and run the single loop's cycle on it); True when that cycle's
        command stepped the plant (lockstep: the next state is due)."""
        if self.stepper.stats.published == 0 and not self.graph_ready():
            return False  # the graph is not all there yet (a recorder would miss the start)
        st = self.stepper.state
        t_ns = self.stepper.stamp
        # The state first: it starts the next tick's chain; /clock is off its critical path.
        self.state_pub.publish(self.state_enc.encode(t_ns, st.q, st.qd, st.tau))
        self.clock_pub.publish(self.clock_enc.encode(t_ns))
        self.stepper.published(time.monotonic())
        stepped = False
        if self.link is not None:
            cmd = self.link.cycle(wire.JointStateData(t_ns, None, st.q, st.qd, st.tau,
                                                      self.session_bytes))
            if cmd is not None:
                stepped = self.stepper.on_command(cmd[0], cmd[1], time.monotonic(),
                                                  same_cycle=True)
        elif self.lockstep:
            self.timer.reset()  # the timer fires only when the answer is late
        if self.stepper.done:
            self.get_logger().info(f"duration {self.stepper.duration} s reached")
            rclpy.try_shutdown()
        return stepped

    def graph_ready(self) -> bool:
        """`wait_for_subscribers` on /joint_states, then `start_delay` s more (wall) for the
        other nodes' endpoints to be discovered too."""
        count = self.state_pub.get_subscription_count()
        if count < self.wait_for_subscribers:
            if not self.wait_warned and time.monotonic() - self.waiting_since > WAIT_WARNING:
                self.wait_warned = True
                self.get_logger().warning(
                    f"waiting for {self.wait_for_subscribers} /joint_states subscribers "
                    f"before the first state: {count} after {WAIT_WARNING:g} s (a node of "
                    "the graph is missing?)")
            return False
        if self.ready_at is None:
            self.ready_at = time.monotonic() + self.start_delay
        if time.monotonic() < self.ready_at:
            return False
        # The graph's subscribers are matched by now: a bridge already there, which a
        # loaded machine's discovery may not have shown at start, shows now (exit 4).
        return self.guard.confirm()

    def on_command(self, data: bytes) -> None:
        try:
            msg = wire.decode_joint_state(data)
        except wire.WireError as exc:
            self.stepper.stats.invalid_commands += 1
            self.warn_invalid(f"not a valid message: /effort_command: {exc}")
            return
        _, _, effort = msg.arrays()  # by joint name (an invalid or partial one is refused)
        if self.stepper.on_command(msg.stamp_ns, effort, time.monotonic()):
            self.publish()

    def on_timer(self) -> None:
        if self.stepper.done:
            return
        now = time.monotonic()
        if self.stats_period > 0 and now >= self.next_stats:
            self.next_stats = now + self.stats_period
            self.get_logger().info(f"t = {self.stepper.state.t:.3f} s: "
                                   f"{self.stepper.stats.summary()}")
        if self.lockstep and self.link is not None:
            self.run_cycles(now)
        elif self.lockstep:
            if self.stepper.poll(now):
                self.publish()
        else:
            self.stepper.tick(now)
            self.publish()

    def run_cycles(self, now: float) -> None:
        """The single loop in lockstep: cycle after cycle (state, controller, step) for
        `LINKED_BATCH_S`; a state no command answered is the pacer's to re-send, as in the
        graph (`poll`)."""
        due = self.due or self.stepper.stats.published == 0 or bool(self.stepper.poll(now))
        end = now + LINKED_BATCH_S
        while due and not self.stepper.done:
            due = self.publish()
            if time.monotonic() >= end:
                break
        self.due = due

    def on_shutdown(self) -> None:
        quiet_logger(self).info(f"t = {self.stepper.state.t:.3f} s: {self.stepper.stats.summary()}")


def make_nodes() -> SimBridgeNode | list:
    """The bridge, and with `single_loop` the task QP and the inner loop linked to it."""
    bridge = SimBridgeNode()
    if not bridge.single_loop:
        return bridge
    from .single_loop import SingleLoop

    return SingleLoop(bridge).nodes


def main(argv: list[str] | None = None) -> int:
    return spin(make_nodes, argv)


if __name__ == "__main__":
    from .common import exit_process  # ends the process without finalisation

    exit_process(main())
