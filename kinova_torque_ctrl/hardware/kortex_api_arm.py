"""The real Gen3 behind the `KortexArm` protocol (`hardware.kortex_client`): `KortexApiArm`
on Kinova's `kortex_api` (TCP 10000 for configuration, UDP 10001 for the 1 kHz cyclic
exchange, one session each), imported lazily (`import_kortex_api`) so that the package
imports, and the emulated arm runs, without Kinova's wheel; `ConnectionConfig`, its address,
credentials and timeouts.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.fields import param
from ..core.gen3 import NV
from .kortex_client import (
    ACTUATOR_DEVICE_TYPES,
    DEVICE_IDS,
    INSTALL_HINT,
    LOGIN_REFUSED,
    REPLY_TIMEOUTS,
    SESSION_GONE,
    ControlMode,
    CyclicCommand,
    CyclicFeedback,
    KortexCommandError,
    KortexConnectionError,
    KortexError,
    KortexLoginError,
    KortexSessionError,
    KortexUnavailableError,
    ReplyTimeoutError,
    ServoingMode,
    describe_kortex,
    sub_error,
)


def import_kortex_api() -> dict[str, Any]:
    """Import the kortex_api modules the real arm uses, or raise KortexUnavailableError."""
    import collections
    import collections.abc

    # kortex_api 2.6 still does `collections.MutableMapping` (removed in Python 3.10);
    # Kinova's own examples alias it before importing.
    if not hasattr(collections, "MutableMapping"):
        collections.MutableMapping = collections.abc.MutableMapping  # type: ignore[attr-defined]
    try:
        from kortex_api.autogen.client_stubs.ActuatorConfigClientRpc import (
            ActuatorConfigClient,
        )
        from kortex_api.autogen.client_stubs.BaseClientRpc import BaseClient
        from kortex_api.autogen.client_stubs.BaseCyclicClientRpc import BaseCyclicClient
        from kortex_api.autogen.client_stubs.DeviceManagerClientRpc import (
            DeviceManagerClient,
        )
        from kortex_api.autogen.messages import (
            ActuatorConfig_pb2,
            Base_pb2,
            BaseCyclic_pb2,
            Common_pb2,
            Session_pb2,
        )
        from kortex_api.Exceptions.KClientException import KClientException
        from kortex_api.Exceptions.KServerException import KServerException
        from kortex_api.RouterClient import RouterClient, RouterClientSendOptions
        from kortex_api.SessionManager import SessionManager
        from kortex_api.TCPTransport import TCPTransport
        from kortex_api.UDPTransport import UDPTransport
    except ImportError as exc:
        raise KortexUnavailableError(f"{INSTALL_HINT} (import failed: {exc})") from exc
    return {
        "ActuatorConfigClient": ActuatorConfigClient, "BaseClient": BaseClient,
        "BaseCyclicClient": BaseCyclicClient, "DeviceManagerClient": DeviceManagerClient,
        "ActuatorConfig_pb2": ActuatorConfig_pb2, "Base_pb2": Base_pb2,
        "BaseCyclic_pb2": BaseCyclic_pb2, "Common_pb2": Common_pb2, "Session_pb2": Session_pb2,
        "KClientException": KClientException, "KServerException": KServerException,
        "RouterClient": RouterClient, "RouterClientSendOptions": RouterClientSendOptions,
        "SessionManager": SessionManager, "TCPTransport": TCPTransport,
        "UDPTransport": UDPTransport,
    }


@dataclass(frozen=True)
class ConnectionConfig:
    """Where the arm is and how to log in. Timeouts in ms (Kortex's units)."""

    ip: str = param("192.168.1.10", doc="the arm's address (the factory one)")
    username: str = param("admin", doc="the arm's account (Kinova's factory one: change it)")
    password: str = param("admin", doc="its password")
    tcp_port: int = param(10000, lo=1, hi=65535,
                          doc="the configuration router's port (sessions, modes)")
    udp_port: int = param(10001, lo=1, hi=65535,
                          doc="the cyclic router's port (BaseCyclic.Refresh)")
    session_inactivity_timeout_ms: int = param(60000, lo=1,
                                               doc="ms: the arm ends an idle session")
    connection_inactivity_timeout_ms: int = param(2000, lo=1,
                                                  doc="ms: the arm drops a silent connection")
    call_retries: int = param(3, lo=1, hi=100,
                              doc="attempts at RefreshFeedback and SetControlMode before "
                                  "giving up (Kinova's SendCallWithRetry: 3)")
    call_timeout_ms: int = param(2000, lo=1, hi=60000,
                                 doc="ms: a configuration call's reply timeout (servoing and "
                                     "control modes, faults, discovery; Kortex's default, "
                                     "10 s, would make the exit on a dead link take minutes)")
    feedback_timeout_ms: int = param(1000, lo=1, hi=60000,
                                     doc="ms: a RefreshFeedback's reply timeout (Kortex's "
                                         "default, 10 s, is the send options')")
    action_timeout_ms: int = param(20000, lo=1, hi=600000,
                                   doc="ms: move_home waits this long for the Home action's "
                                       "END (Kinova's example: 20 s)")


class KortexApiArm:
    """`KortexArm` over Kinova's kortex_api: two routers (TCP config, UDP cyclic), sessions.

    Construction connects and logs in on both routers, then discovers the actuators
    (DeviceManagerClient.ReadAllDevices: the handles of actuator type, ordered by `order`;
    exactly 7 or KortexError); the bridge's actuator k (1..7) is device `device_ids[k - 1]`.
    RefreshFeedback and SetControlMode are tried `call_retries` times, as Kinova's example's
    SendCallWithRetry does. `close()` closes both sessions, then disconnects both transports,
    and is safe to call on every exit path. Needs the kortex_api wheel (see INSTALL_HINT).
    """

    def __init__(self, conn: ConnectionConfig) -> None:
        k = import_kortex_api()
        self._k = k
        self.conn = conn
        self._closed = False
        self._links: list[tuple[Any, Any]] = []  # (transport, session manager | None)
        self._errors = (k["KServerException"], k["KClientException"], *REPLY_TIMEOUTS)
        #: the links ("tcp", "udp") a call got no answer on, after all its attempts: later
        #: calls there are tried once (an exit on a pulled cable must not take minutes)
        self.silent: set[str] = set()
        self._call_opts = self._make_options(conn.call_timeout_ms)
        try:
            self._router = self._connect(k["TCPTransport"](), conn.tcp_port)
            self._router_rt = self._connect(k["UDPTransport"](), conn.udp_port)
        except Exception as exc:
            self.close()
            if sub_error(exc) in LOGIN_REFUSED:
                raise KortexLoginError(
                    f"the arm at {conn.ip} refused the login of {conn.username!r}: "
                    f"{describe_kortex(exc)} (check the username and password)") from None
            raise KortexConnectionError(
                f"cannot connect to the arm at {conn.ip} (TCP {conn.tcp_port}, "
                f"UDP {conn.udp_port}) as {conn.username!r}: {exc}") from exc
        self.base = k["BaseClient"](self._router)
        self.actuator_config = k["ActuatorConfigClient"](self._router)
        self.device_manager = k["DeviceManagerClient"](self._router)
        self.base_cyclic = k["BaseCyclicClient"](self._router_rt)
        try:
            self.device_ids = self._discover()
        except BaseException:
            self.close()
            raise
        self._cmd = k["BaseCyclic_pb2"].Command()
        for _ in range(NV):
            self._cmd.actuators.add()
        self._send_opts: dict[float, Any] = {}
        self._not_position: set[int] = set()  # actuators this client put out of POSITION
        self._feedback_opts = self._make_options(conn.feedback_timeout_ms)

    def _connect(self, transport: Any, port: int) -> Any:
        k, c = self._k, self.conn
        # errorCallback=None: RouterClient then uses its own bound basicErrorCallback (passing
        # the unbound `RouterClient.basicErrorCallback`, as Kinova's utilities do, would call
        # it with the exception as `self`).
        router = k["RouterClient"](transport, None)
        self._links.append((transport, None))  # connect may fail half-way: disconnect anyway
        transport.connect(c.ip, port)
        info = k["Session_pb2"].CreateSessionInfo()
        info.username = c.username
        info.password = c.password
        info.session_inactivity_timeout = c.session_inactivity_timeout_ms
        info.connection_inactivity_timeout = c.connection_inactivity_timeout_ms
        session = k["SessionManager"](router)
        session.CreateSession(info)
        self._links[-1] = (transport, session)
        return router

    def _discover(self) -> tuple[int, ...]:
        """The actuators' device ids, by device type as Kinova's example finds them."""
        handles = self._call("ReadAllDevices", self.device_manager.ReadAllDevices)
        common = self._k["Common_pb2"]
        kinds = {getattr(common, n) for n in ACTUATOR_DEVICE_TYPES if hasattr(common, n)}
        acts = sorted((h for h in handles.device_handle if h.device_type in kinds),
                      key=lambda h: h.order)
        ids = tuple(int(h.device_identifier) for h in acts)
        if len(ids) != NV or len(set(ids)) != NV:
            raise KortexError(
                f"the arm at {self.conn.ip} reports {len(ids)} actuators (device ids "
                f"{list(ids)}), this bridge drives a {NV}-actuator Gen3: refused")
        return ids

    def _make_options(self, timeout_ms: int) -> Any:
        opts = self._k["RouterClientSendOptions"]()
        opts.andForget = False
        opts.delay_ms = 0
        opts.timeout_ms = int(timeout_ms)
        return opts

    def _options(self, timeout: float) -> Any:
        opts = self._send_opts.get(timeout)
        if opts is None:
            opts = self._send_opts[timeout] = self._make_options(max(1, round(timeout * 1e3)))
        return opts

    def _call(self, what: str, fn, *args, attempts: int = 1, link: str = "tcp",
              options: Any = None) -> Any:
        """fn(*args, options=...), tried `attempts` times on a Kortex error or no answer
        (Kinova's SendCallWithRetry retries on any failure), once on a link that has gone
        silent; the last failure as KortexCommandError (KortexSessionError when the arm no
        longer knows the session: never retried)."""
        opts = self._call_opts if options is None else options
        if link in self.silent:
            attempts = 1
        for attempt in range(1, attempts + 1):
            try:
                out = fn(*args, options=opts)
            except self._errors as exc:
                server = isinstance(exc, self._k["KServerException"])
                if server and sub_error(exc) == SESSION_GONE:
                    raise KortexSessionError(
                        f"{what}: the session has expired or the arm restarted: "
                        f"{describe_kortex(exc)}") from exc
                if attempt < attempts:
                    continue
                tries = f" ({attempts} attempts)" if attempts > 1 else ""
                if server:
                    raise KortexCommandError(
                        f"{what}: the arm refused{tries}: {describe_kortex(exc)}") from exc
                self.silent.add(link)
                raise KortexCommandError(
                    f"{what}: no answer{tries}: {type(exc).__name__} {exc}") from exc
            else:
                self.silent.discard(link)
                return out
        raise AssertionError("unreachable")

    # -- KortexArm -------------------------------------------------------------------------
    def refresh_feedback(self, timeout: float | None = None) -> CyclicFeedback:
        """Without `timeout`: `call_retries` attempts of `feedback_timeout_ms` each (the
        start); with it: one attempt, as a cyclic Refresh (a lost reply costs one cycle)."""
        if timeout is None:
            fb = self._call("RefreshFeedback", self.base_cyclic.RefreshFeedback, 0,
                            attempts=self.conn.call_retries, link="udp",
                            options=self._feedback_opts)
            return _from_pb(fb)
        return self._cyclic("RefreshFeedback", self.base_cyclic.RefreshFeedback, timeout, 0,
                            self._options(timeout))

    def _cyclic(self, name: str, call, timeout: float, *args) -> CyclicFeedback:
        """One cyclic exchange (one attempt): a lost reply is a ReplyTimeoutError (the cycle
        counts it), a refusal a KortexCommandError."""
        try:
            fb = call(*args)
        except (self._k["KClientException"], *REPLY_TIMEOUTS) as exc:
            raise ReplyTimeoutError(
                f"{name}: no reply within {timeout * 1e3:.1f} ms: "
                f"{type(exc).__name__} {exc}") from exc
        except self._k["KServerException"] as exc:
            if sub_error(exc) == SESSION_GONE:
                raise KortexSessionError(f"{name}: the session has expired or the arm "
                                         f"restarted: {describe_kortex(exc)}") from exc
            raise KortexCommandError(f"{name}: the arm refused: {describe_kortex(exc)}") \
                from exc
        self.silent.discard("udp")
        return _from_pb(fb)

    def set_servoing_mode(self, mode: ServoingMode) -> None:
        info = self._k["Base_pb2"].ServoingModeInformation()
        info.servoing_mode = int(mode)
        self._call(f"SetServoingMode({mode.name})", self.base.SetServoingMode, info)

    def set_control_mode(self, actuator: int, mode: ControlMode) -> None:
        """Actuator `actuator` (1..7) -> its discovered device id."""
        if actuator not in DEVICE_IDS:
            raise ValueError(f"actuator must be in 1..{NV}, got {actuator}")
        device = self.device_ids[actuator - 1]
        info = self._k["ActuatorConfig_pb2"].ControlModeInformation()
        info.control_mode = int(mode)
        self._call(f"SetControlMode(actuator {actuator}, device {device}, {mode.name})",
                   self.actuator_config.SetControlMode, info, device,
                   attempts=self.conn.call_retries)
        if mode == ControlMode.POSITION:
            self._not_position.discard(actuator)
        else:
            self._not_position.add(actuator)

    def send(self, command: CyclicCommand, timeout: float) -> CyclicFeedback:
        cmd = self._cmd
        cmd.frame_id = int(command.frame_id)
        # One tolist() a column (Python ints and floats, as the messages take them), not a
        # numpy scalar's int()/float() per field: 42 fields at 1 kHz.
        rows = zip(cmd.actuators,
                   np.asarray(command.command_id, dtype=np.int64).tolist(),
                   np.asarray(command.flags, dtype=np.int64).tolist(),
                   np.asarray(command.position, dtype=float).tolist(),
                   np.asarray(command.velocity, dtype=float).tolist(),
                   np.asarray(command.torque_joint, dtype=float).tolist(),
                   np.asarray(command.current_motor, dtype=float).tolist(), strict=True)
        for a, command_id, flags, position, velocity, torque, current in rows:
            a.command_id = command_id
            a.flags = flags
            a.position = position
            a.velocity = velocity
            a.torque_joint = torque
            a.current_motor = current
        return self._cyclic("Refresh", self.base_cyclic.Refresh, timeout, cmd, 0,
                            self._options(timeout))

    def clear_faults(self) -> None:
        self._call("ClearFaults", self.base.ClearFaults)

    # -- beyond KortexArm ------------------------------------------------------------------
    def move_home(self, timeout: float | None = None) -> None:
        """Kinova's MoveToHomePosition: single-level servoing, the REACH_JOINT_ANGLES action
        named "Home", executed; returns at its ACTION_END, KortexCommandError on
        ACTION_ABORT, on no such action or when nothing ends it within `timeout` s
        (default: action_timeout_ms). Refused while an actuator this client switched is
        out of POSITION mode (torque control runs: stop the bridge first)."""
        if self._not_position:
            raise KortexCommandError(
                f"move_home: actuators {sorted(self._not_position)} are not in POSITION mode "
                "(stop torque control first)")
        pb = self._k["Base_pb2"]
        wait = self.conn.action_timeout_ms * 1e-3 if timeout is None else timeout
        self.set_servoing_mode(ServoingMode.SINGLE_LEVEL_SERVOING)
        req = pb.RequestedActionType()
        req.action_type = pb.REACH_JOINT_ANGLES
        actions = self._call("ReadAllActions", self.base.ReadAllActions, req)
        handle = None
        for action in actions.action_list:
            if action.name == "Home":
                handle = action.handle
        if handle is None:
            raise KortexCommandError(
                "the arm has no REACH_JOINT_ANGLES action named 'Home' (the factory one)")
        done = threading.Event()
        events: list[int] = []

        def on_action(notification: Any) -> None:
            if notification.action_event in (pb.ACTION_END, pb.ACTION_ABORT):
                events.append(notification.action_event)
                done.set()

        sub = self._call("OnNotificationActionTopic", self.base.OnNotificationActionTopic,
                         on_action, pb.NotificationOptions())
        try:
            self._call("ExecuteActionFromReference(Home)",
                       self.base.ExecuteActionFromReference, handle)
            finished = done.wait(wait)
        finally:
            try:
                self.base.Unsubscribe(sub)
            except Exception:  # the outcome below matters more than a failed unsubscribe
                pass
        if not finished:
            raise KortexCommandError(f"Home: no ACTION_END within {wait:.1f} s")
        if events[0] != pb.ACTION_END:
            raise KortexCommandError("Home: the arm aborted the action (ACTION_ABORT)")

    def close(self) -> None:
        """Close both sessions, then disconnect both transports; each step tried even if one
        before failed. Idempotent."""
        if self._closed:
            return
        self._closed = True
        links, self._links = self._links, []
        for _transport, session in reversed(links):
            if session is None:
                continue
            try:
                session.CloseSession(self._make_options(min(1000, self.conn.call_timeout_ms)))
            except Exception:  # closing on an exit path: a dead link must not hide the cause
                pass
        for transport, _session in reversed(links):
            try:
                transport.disconnect()
            except Exception:
                pass


def _from_pb(fb: Any) -> CyclicFeedback:
    """BaseCyclic_pb2.Feedback -> CyclicFeedback (first 7 actuators).

    The torque is raw: `ActuatorFeedback.torque` as the arm sends it, no sign changed here.
    Its sign against the joint's positive direction (the URDF's, which `torque_joint`
    commands use) is contested in public sources:
    - Kinova's api_python/examples/108-Gen3_torque_control/01-torque_control_cyclic.py,
      RunCyclic: `init_first_torque = -self.base_feedback.actuators[0].torque  # Torque
      measure is reversed compared to actuator direction`; yet its InitCyclic sends the first
      frame with `torque_joint = self.base_feedback.actuators[0].torque`, unnegated;
    - peanut-robotics/ros_kortex, kortex_driver/src/non-generated/hardware_interface.cpp
      (a ros_control interface for torque control): `eff[i] = -current_state.actuators(i).
      torque()`;
    - Kinovarobotics/ros2_kortex, kortex_driver/src/hardware_interface.cpp (Kinova's ROS 2
      driver, position/velocity only): `arm_efforts_[i] = feedback_.actuators(i).torque()`,
      unnegated;
    - Kinovarobotics/Kinova-kortex2_Gen3_G3L issue #98: a constant +2 N m commanded on a
      joint read back between -1.8 and -0.9 N m.
    So raw here means the arm's own convention; `KortexBridgeConfig.measured_torque_sign`
    (bridge_core) turns it into the joint's, and must be checked against gravity on the arm.
    """
    acts = list(fb.actuators)[:NV]
    if len(acts) != NV:
        raise KortexCommandError(f"feedback has {len(acts)} actuators, expected {NV}")
    # Two arrays (the floats, the ints), one row a field, each field's (7,) a row of them:
    # 2 conversions a cycle instead of 17.
    (position, velocity, torque, current_motor, voltage, temperature_motor,
     temperature_core) = np.array(
        [(a.position, a.velocity, a.torque, a.current_motor, a.voltage, a.temperature_motor,
          a.temperature_core) for a in acts], dtype=float).T.copy()
    (command_id, fault_bank_a, fault_bank_b, warning_bank_a, warning_bank_b, status_flags,
     jitter_comm) = np.array(
        [(a.command_id, a.fault_bank_a, a.fault_bank_b, a.warning_bank_a, a.warning_bank_b,
          a.status_flags, a.jitter_comm) for a in acts], dtype=np.int64).T.copy()
    return CyclicFeedback(
        position=position,
        velocity=velocity,
        torque=torque,  # raw (docstring)
        current_motor=current_motor,
        command_id=command_id,
        fault_bank_a=fault_bank_a,
        fault_bank_b=fault_bank_b,
        warning_bank_a=warning_bank_a,
        warning_bank_b=warning_bank_b,
        base_fault_bank_a=int(fb.base.fault_bank_a),
        base_fault_bank_b=int(fb.base.fault_bank_b),
        active_state=int(fb.base.active_state),
        status_flags=status_flags,
        jitter_comm=jitter_comm,
        voltage=voltage,
        temperature_motor=temperature_motor,
        temperature_core=temperature_core,
    )
