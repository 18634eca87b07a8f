"""The stand-in's arm side: what answers the kortex_api calls, on the package's emulated arm.

`serve(arm, ip, tcp_port, udp_port, devices)` puts `arm` (an `EmulatedKortexArm`, the
package's one test double) at that address: a `TCPTransport` connecting to (ip, tcp_port) or a
`UDPTransport` to (ip, udp_port) then reaches it, and every call made through a RouterClient
on that transport is answered by the returned `Server`:

- SessionManager.CreateSession / CloseSession: one session per router, recorded in
  `Server.sessions` (port -> username); any other call on a router without a session is
  refused with a KServerException (sub code INVALID_SESSION), as the arm refuses an
  unauthenticated call; a wrong password or user is refused (`Server.gen3.users`);
- DeviceManagerClient.ReadAllDevices: `devices` (default `gen3_devices()`: the base, four big
  and three small actuators with device ids 1..7, the interconnect; the base's and the
  interconnect's ids are made up, Kinova's pages give none);
- BaseCyclicClient.Refresh(command): the pb-like Command becomes a `CyclicCommand` and goes to
  `arm.send(command, options.getTimeoutInSecond())`; RefreshFeedback -> `arm.refresh_feedback`;
  the `CyclicFeedback` comes back as a pb-like Feedback with every field the client reads
  (floats rounded to float32, as the real 32-bit fields are);
- BaseClient.SetServoingMode -> `arm.set_servoing_mode`, ClearFaults -> `arm.clear_faults`;
- ActuatorConfigClient.SetControlMode(info, device_id) -> `arm.set_control_mode(k, mode)`,
  k = the device's rank among the actuators by `order` (1..7); an unknown id is refused;
- BaseClient.ReadAllActions(REACH_JOINT_ANGLES): the arm's three factory actions ("Retract",
  "Home", "Packaging"); ExecuteActionFromReference(handle of "Home"), in single-level
  servoing only, returns at once and, on a thread of its own as the arm's notifications
  come, sends ACTION_START, moves the emulated plant to `home_deg` (Kinova's Home, (0, 15,
  180, 230, 0, 55, 90) deg) and sends ACTION_END to every OnNotificationActionTopic
  subscriber. The move is the base's own joint-space motion: the plant is stepped under
  gravity + a PD on a cosine-profiled joint trajectory (continuous joints the short way
  round), at most 0.5 rad/s, then held 0.5 s. The emulated arm's plant time advances;
  its own tick counter does not (the emulated arm counts low-level Refreshes only).
  `action_outcome = "abort"` sends ACTION_ABORT instead, "silent" nothing after START.

Errors as the real arm gives them: a `KortexError` the emulated arm raises becomes a
KServerException (the arm's error frame); a reply the emulated arm drops
(`ReplyTimeoutError`) is never answered, so the stub's `future.result(timeout)` raises
`concurrent.futures.TimeoutError`, as Kinova's generated stubs do.

A real Gen3's behaviours over its link (reply latency, lost replies, a pulled cable, session
expiry, the arm in wall time, latched faults, the e-stop) are switches of `Server.gen3`
(kortex_api._gen3, whose docstring cites Kinova's pages for each), all off by default.

Served from another process's environment (a whole graph on the stand-in):
`kortex_api._from_env`.

Test controls: `log` (ordered (client, method, summary) of every call, transport connects and
disconnects included, failed attempts too), `calls(client, method)`, `stop_replying()` (the
BaseCyclic service answers nothing any more: Refresh and RefreshFeedback time out; its
requests never reach the arm; TCP calls and session calls still answered),
`fail_next(client, method, exc, times)` (the next calls raise `exc`: a KServerException or
KClientException comes back through the future as the real ones do, NO_REPLY is never
answered, anything else is raised by the transport's send, which RouterClient lets through).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np

from kinova_torque_ctrl.core.gen3 import NV
from kinova_torque_ctrl.hardware.kortex_client import (
    ControlMode,
    CyclicCommand,
    CyclicFeedback,
    KortexError,
    ReplyTimeoutError,
    ServoingMode,
)
from kinova_torque_ctrl.hardware.kortex_units import CONTINUOUS, wrap_pi

from ._from_env import autoserve
from ._gen3 import Gen3, Latency, Refused, Reply
from .autogen.messages import Base_pb2, BaseCyclic_pb2, Common_pb2, DeviceManager_pb2
from .autogen.messages.ActuatorConfig_pb2 import ControlMode as PbControlMode
from .Exceptions.KClientException import KClientException
from .Exceptions.KException import KException
from .Exceptions.KServerException import KServerException
from .RouterClient import RouterClientSendOptions

KINOVA_HOME_DEG: tuple[float, ...] = (0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0)
ACTIONS: dict[int, str] = {1: "Retract", 2: "Home", 3: "Packaging"}  # identifier -> name
NO_REPLY = object()  # fail_next(...): this call is never answered
HOME_SPEED = 0.5  # rad/s, the Home motion's peak joint speed
HOME_SETTLE = 0.5  # s held at the home pose before ACTION_END

Entry = tuple[str, str, str]


@dataclass(frozen=True)
class Device:
    """One DeviceHandle: Common.DeviceTypes value, device identifier, order."""

    device_type: int
    device_identifier: int
    order: int


def gen3_devices(actuator_ids: Iterable[int] = range(1, NV + 1)) -> list[Device]:
    """A Gen3's devices: base, big actuators (the first four), small ones, interconnect."""
    ids = list(actuator_ids)
    top = max(ids, default=0)
    out = [Device(Common_pb2.BASE, top + 1, 0)]
    for k, dev in enumerate(ids):
        kind = Common_pb2.BIG_ACTUATOR if k < 4 else Common_pb2.SMALL_ACTUATOR
        out.append(Device(kind, dev, k + 1))
    out.append(Device(Common_pb2.INTERCONNECT, top + 2, len(ids) + 1))
    return out


_ACTUATOR_TYPES = (Common_pb2.BIG_ACTUATOR, Common_pb2.SMALL_ACTUATOR,
                   Common_pb2.MEDIUM_ACTUATOR, Common_pb2.XBIG_ACTUATOR)
_SERVERS: dict[tuple[str, int], Server] = {}


class Server:
    """The emulated arm behind one address (module docstring)."""

    def __init__(self, arm: Any, ip: str, tcp_port: int, udp_port: int,
                 devices: Iterable[Device], home_deg: Iterable[float]) -> None:
        self.arm = arm
        self.ip, self.tcp_port, self.udp_port = ip, tcp_port, udp_port
        self.devices = list(devices)
        self.home_deg = np.asarray(tuple(home_deg), dtype=float)
        self.log: list[Entry] = []
        #: called with each call's Entry as it is made (`_from_env.Journal`)
        self.observers: list[Callable[[Entry], None]] = []
        self.sessions: dict[int, str] = {}  # port -> username of its open session
        self.connected: set[int] = set()  # ports with a transport connected
        self.cyclic_replies = True
        #: s each Refresh took on the arm's side, in this process (the emulated arm's step,
        #: its messages): work a real arm does in its own hardware
        self.refresh_work: deque[float] = deque(maxlen=600_000)  # the last 10 min at 1 kHz
        self.action_outcome = "end"  # end | abort | silent
        self._failures: dict[tuple[str, str], list[Any]] = {}
        self._subscribers: dict[int, Callable[[Any], None]] = {}
        self._next_handle = 1
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._arrival = 0.0  # the call being answered: its arrival on the arm's clock
        #: the behaviours of a real Gen3 (kortex_api._gen3), each a switch, all off
        self.gen3 = Gen3(self)

    # -- test controls -----------------------------------------------------------------------
    def stop_replying(self) -> None:
        self.cyclic_replies = False

    def resume_replying(self) -> None:
        self.cyclic_replies = True

    def fail_next(self, client: str, method: str, exc: Any = NO_REPLY, times: int = 1) -> None:
        with self._lock:
            self._failures.setdefault((client, method), []).extend([exc] * times)

    def calls(self, client: str | None = None, method: str | None = None) -> list[Entry]:
        return [e for e in self.log
                if (client is None or e[0] == client) and (method is None or e[1] == method)]

    def wait_idle(self, timeout: float = 30.0) -> None:
        """Wait for the running actions (Home) to end."""
        for t in list(self._threads):
            t.join(timeout)

    def close(self) -> None:
        self.wait_idle()
        for key in [k for k, s in _SERVERS.items() if s is self]:
            del _SERVERS[key]

    @property
    def actuator_ids(self) -> list[int]:
        acts = [d for d in self.devices if d.device_type in _ACTUATOR_TYPES]
        return [d.device_identifier for d in sorted(acts, key=lambda d: d.order)]

    # -- the link ----------------------------------------------------------------------------
    def request(self, port: int, func: tuple[str, str], payload: Any, device_id: int,
                options: Any) -> Future:
        client, method = func
        entry = (client, method, self._summary(port, method, payload, device_id))
        self.log.append(entry)
        for observe in self.observers:
            observe(entry)
        future: Future = Future()
        with self._lock:
            queue = self._failures.get(func)
            injected = queue.pop(0) if queue else None
        if injected is NO_REPLY:
            return future
        if injected is not None:
            if isinstance(injected, KException):
                future.set_exception(injected)
                return future
            raise injected  # the transport's own error: RouterClient.send raises it as is
        if client == "BaseCyclicClient" and not self.cyclic_replies:
            return future
        g = self.gen3
        sent, arrival, due = g.arrive(port, client, method)
        if not g.cable:  # pulled: nothing reaches the arm, nothing comes back
            g.lost.append(func)
            return future
        ticks = self.arm.tick
        t_work = time.perf_counter()
        try:
            g.check(port, method, payload)
            self._arrival = arrival
            result = getattr(self, "_h_" + method)(port, payload, device_id, options)
            if method == "Refresh":
                self.refresh_work.append(time.perf_counter() - t_work)
        except ReplyTimeoutError:
            return future  # the emulated arm dropped the reply: nothing comes back
        except Refused as exc:
            future.set_exception(KServerException(str(exc), exc.error_code, exc.sub_code))
            return future
        except (KortexError, ValueError) as exc:
            future.set_exception(KServerException(f"{method}: {exc}"))
            return future
        finally:
            g.stepped(self.arm.tick - ticks)
        if client == "BaseCyclicClient":
            lost = g.reply_lost()
            if isinstance(lost, KException):
                g.lost.append(func)
                future.set_exception(lost)
                return future
            if lost is not None:
                g.lost.append(func)
                return future
        if due > sent:  # a latency: the reply lands then, however long the stand-in took
            reply = Reply(g.clock, sent, due)
            reply.set_result(result)
            return reply
        future.set_result(result)
        return future

    @staticmethod
    def _summary(port: int, method: str, payload: Any, device_id: int) -> str:
        if method == "CreateSession":
            return f"{port} {payload.username}"
        if method == "CloseSession":
            return f"{port}"
        if method == "SetServoingMode":
            return Base_pb2.ServoingMode.Name(payload.servoing_mode)
        if method == "SetControlMode":
            return f"{device_id}:{PbControlMode.Name(payload.control_mode)}"
        if method == "Refresh":
            return f"frame {payload.frame_id}"
        if method in ("ExecuteActionFromReference", "Unsubscribe"):
            return f"{payload.identifier}"
        if method == "ReadAllActions":
            return Base_pb2.ActionType.Name(payload.action_type)
        return ""

    # -- the services ------------------------------------------------------------------------
    def _h_CreateSession(self, port: int, info: Any, device_id: int, options: Any) -> None:
        self.sessions[port] = info.username
        self.gen3.opened(port, info)

    def _h_CloseSession(self, port: int, payload: Any, device_id: int, options: Any) -> None:
        self.sessions.pop(port, None)

    def _h_ReadAllDevices(self, port: int, payload: Any, device_id: int, options: Any) -> Any:
        out = DeviceManager_pb2.DeviceHandles()
        for d in self.devices:
            out.device_handle.add(device_type=d.device_type,
                                  device_identifier=d.device_identifier, order=d.order)
        return out

    def _h_RefreshFeedback(self, port: int, payload: Any, device_id: int,
                           options: Any) -> Any:
        fb = self.arm.refresh_feedback()
        self.gen3.after_step()
        return feedback_pb(self.gen3.decorate(fb, self._arrival))

    def _h_Refresh(self, port: int, command: Any, device_id: int, options: Any) -> Any:
        g = self.gen3
        g.before_refresh(self._arrival, command)
        fb = self.arm.send(cyclic_command(command), options.getTimeoutInSecond())
        g.after_step()
        return feedback_pb(g.decorate(fb, self._arrival))

    def _h_SetServoingMode(self, port: int, info: Any, device_id: int, options: Any) -> None:
        self.arm.set_servoing_mode(ServoingMode(info.servoing_mode))
        if info.servoing_mode == ServoingMode.LOW_LEVEL_SERVOING:
            self.gen3.low_level(self._arrival)

    def _h_ClearFaults(self, port: int, payload: Any, device_id: int, options: Any) -> None:
        self.arm.clear_faults()
        self.gen3.cleared()

    def _h_SetControlMode(self, port: int, info: Any, device_id: int, options: Any) -> None:
        ids = self.actuator_ids
        if device_id not in ids:
            raise KortexError(f"no actuator has device id {device_id} (actuators: {ids})")
        self.arm.set_control_mode(ids.index(device_id) + 1, ControlMode(info.control_mode))

    def _h_ReadAllActions(self, port: int, req: Any, device_id: int, options: Any) -> Any:
        out = Base_pb2.ActionList()
        if req.action_type == Base_pb2.REACH_JOINT_ANGLES:
            for ident, name in ACTIONS.items():
                a = out.action_list.add(name=name)
                a.handle.identifier = ident
                a.handle.action_type = Base_pb2.REACH_JOINT_ANGLES
        return out

    def _h_OnNotificationActionTopic(self, port: int, payload: Any, device_id: int,
                                     options: Any) -> Any:
        callback, _options = payload
        with self._lock:
            ident = self._next_handle
            self._next_handle += 1
            self._subscribers[ident] = callback
        return Common_pb2.NotificationHandle(identifier=ident)

    def _h_Unsubscribe(self, port: int, handle: Any, device_id: int, options: Any) -> None:
        with self._lock:
            self._subscribers.pop(handle.identifier, None)

    def _h_ExecuteActionFromReference(self, port: int, handle: Any, device_id: int,
                                      options: Any) -> Any:
        name = ACTIONS.get(handle.identifier)
        if name != "Home":
            raise KortexError(f"the stand-in executes only 'Home', not {name!r}")
        if self.arm.servoing != ServoingMode.SINGLE_LEVEL_SERVOING:
            raise KortexError("an action needs SINGLE_LEVEL_SERVOING")
        t = threading.Thread(target=self._run_home, args=(handle.identifier,), daemon=True)
        self._threads.append(t)
        t.start()
        return Common_pb2.Empty()

    # -- the Home action ---------------------------------------------------------------------
    def _notify(self, event: int, ident: int) -> None:
        with self._lock:
            subscribers = list(self._subscribers.values())
        for cb in subscribers:
            note = Base_pb2.ActionNotification(action_event=event)
            note.handle.identifier = ident
            note.handle.action_type = Base_pb2.REACH_JOINT_ANGLES
            cb(note)

    def _run_home(self, ident: int) -> None:
        self._notify(Base_pb2.ACTION_START, ident)
        if self.action_outcome == "silent":
            return
        if self.action_outcome == "abort":
            self._notify(Base_pb2.ACTION_ABORT, ident)
            return
        self._move_plant_home()
        self._notify(Base_pb2.ACTION_END, ident)

    def _move_plant_home(self) -> None:
        plant = self.arm.plant
        dt = plant.dt
        q0 = plant.true_state().q.copy()
        # Kortex angles are in [0, 360): 230 deg of a limited joint is -130 deg.
        diff = wrap_pi(np.deg2rad(self.home_deg)) - q0
        delta = np.where(CONTINUOUS, wrap_pi(diff), diff)
        duration = max(1.0, float(np.abs(delta).max()) * np.pi / 2 / HOME_SPEED)
        m = np.diag(plant.mass_matrix())
        w = 30.0  # rad/s
        kp, kd = m * w * w, 2.0 * m * w
        n, settle = round(duration / dt), round(HOME_SETTLE / dt)
        for i in range(n + settle):
            x = min(i * dt / duration, 1.0)
            ref = q0 + 0.5 * (1.0 - np.cos(np.pi * x)) * delta
            refd = (0.5 * np.pi / duration * np.sin(np.pi * x)) * delta if x < 1.0 else 0.0
            st = plant.true_state()
            plant.step(plant.bias_forces() + kp * (ref - st.q) + kd * (refd - st.qd))
        self.arm.hold_here()  # the base holds Home, as after the real action


# -- conversions ------------------------------------------------------------------------------
def cyclic_command(cmd: Any) -> CyclicCommand:
    """BaseCyclic_pb2.Command -> CyclicCommand (the arm's 7 actuators, in order)."""
    acts = list(cmd.actuators)
    if len(acts) != NV:
        raise KortexError(f"the command has {len(acts)} actuators, the arm {NV}")

    def col(name: str, dtype: Any = float) -> np.ndarray:
        return np.array([getattr(a, name) for a in acts], dtype=dtype)

    return CyclicCommand(frame_id=int(cmd.frame_id), command_id=col("command_id", np.int64),
                         flags=col("flags", np.int64), position=col("position"),
                         velocity=col("velocity"), torque_joint=col("torque_joint"),
                         current_motor=col("current_motor"))


_FLOATS = ("position", "velocity", "torque", "current_motor", "voltage", "temperature_motor",
           "temperature_core")
_INTS = ("command_id", "status_flags", "jitter_comm", "fault_bank_a", "fault_bank_b",
         "warning_bank_a", "warning_bank_b")


def feedback_pb(fb: CyclicFeedback) -> Any:
    """CyclicFeedback -> BaseCyclic_pb2.Feedback."""
    out = BaseCyclic_pb2.Feedback()
    out.base.active_state = int(fb.active_state)
    out.base.fault_bank_a = int(fb.base_fault_bank_a)
    out.base.fault_bank_b = int(fb.base_fault_bank_b)
    # The arm's side writes its own message: each column rounded to float32 at once, and
    # set past the field checks (they are there for what the client writes).
    floats = {name: np.asarray(getattr(fb, name), dtype=np.float32).tolist()
              for name in _FLOATS}
    ints = {name: np.asarray(getattr(fb, name)).astype(int).tolist() for name in _INTS}
    for k in range(NV):
        a = out.actuators.add()
        fields = vars(a)
        for name, col in floats.items():
            fields[name] = col[k]
        for name, icol in ints.items():
            fields[name] = icol[k]
    return out


# -- the registry and the stubs' one call ----------------------------------------------------
def serve(arm: Any, ip: str = "192.168.1.10", tcp_port: int = 10000, udp_port: int = 10001,
          devices: Iterable[Device] | None = None,
          home_deg: Iterable[float] = KINOVA_HOME_DEG) -> Server:
    """Put `arm` at (ip, tcp_port) and (ip, udp_port); the Server answers for it."""
    server = Server(arm, ip, tcp_port, udp_port,
                    gen3_devices() if devices is None else devices, home_deg)
    _SERVERS[(ip, tcp_port)] = server
    _SERVERS[(ip, udp_port)] = server
    return server


def reset() -> None:
    """Stop serving every arm."""
    for server in set(_SERVERS.values()):
        server.close()
    _SERVERS.clear()


def call(router: Any, client: str, method: str, request: Any, device_id: int,
         options: Any) -> Any:
    """What every generated stub method does: send, then wait for the reply's future."""
    if options is None:
        options = RouterClientSendOptions()
    future = router.send(request, 1, (client, method), device_id, options)
    return future.result(options.getTimeoutInSecond())


class Transport:
    """TCPTransport / UDPTransport: connect(ip, port) reaches the arm served there."""

    def __init__(self) -> None:
        self._server: Server | None = None
        self._where = ""
        self._port = 0

    def connect(self, ip: str, port: int) -> None:
        server = _SERVERS.get((ip, int(port)))
        if server is None and not any(k[0] == ip for k in _SERVERS):
            server = autoserve(ip)  # KORTEX_STANDIN_SERVE set: this process serves one
            server = None if server is None else _SERVERS.get((ip, int(port)))
        kind = type(self).__name__
        wanted = None if server is None else (
            server.tcp_port if kind == "TCPTransport" else server.udp_port)
        if server is None or wanted != int(port):
            raise ConnectionRefusedError(
                f"stand-in {kind}: nothing served at {ip}:{port} (kortex_api._standin.serve)")
        self._server, self._port, self._where = server, int(port), f"{ip}:{port}"
        server.connected.add(self._port)
        server.log.append((kind, "connect", self._where))

    def disconnect(self) -> None:
        server = self._server
        if server is None:
            return
        server.log.append((type(self).__name__, "disconnect", self._where))
        server.connected.discard(self._port)
        self._server = None

    def getMaxTxBufferSize(self) -> int:
        return 0

    def _request(self, func: tuple[str, str], payload: Any, device_id: int,
                 options: Any) -> Future:
        if self._server is None:
            raise OSError(f"stand-in {type(self).__name__}: not connected")
        return self._server.request(self._port, func, payload, device_id, options)


__all__ = [
    "ACTIONS",
    "KINOVA_HOME_DEG",
    "NO_REPLY",
    "Device",
    "KClientException",
    "KServerException",
    "Latency",
    "Server",
    "gen3_devices",
    "reset",
    "serve",
]
