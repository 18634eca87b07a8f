"""The stand-in served in another process: a whole graph's `kortex_bridge` on it.

A test (or a person trying the arm's path without an arm) puts this folder first on
PYTHONPATH and sets `KORTEX_STANDIN_SERVE`; the processes of the graph inherit both, and the
first `TCPTransport`/`UDPTransport.connect(ip, port)` of a process that finds nothing served
at `ip` serves an `EmulatedKortexArm` on a MuJoCo plant there (Kinova's ports: TCP 10000,
UDP 10001) before it connects. In the Kortex bridge that process is its 1 kHz child
(`hardware/cyclic/child.py`, `make_arm`), the one that talks to the arm: the node's own
process never connects. Nothing opens a socket: the stand-in's transports are in-process.

- `KORTEX_STANDIN_SERVE`: a JSON object (`{}` for the defaults) of the arm's switches:
  `"plant"`: PlantConfig fields (`{"payload": {"mass": 1.25}}`); `"latency"`: `{}` or
  `_gen3.Latency`'s fields (the Refresh round trip); `"wall_clock"`: true (the arm in wall
  time, gravity acting between Refreshes); `"users"`: {username: password}.
- `KORTEX_STANDIN_JOURNAL`: a file that gets one JSON line per call other than the 1 kHz
  ones (Refresh, RefreshFeedback) as it is made, `{"t": time.time(), "client", "method",
  "summary"}` (sessions, servoing and control modes, in their order), and at the process's
  exit one line `{"t", "exit": {"servoing", "modes", "sessions", "refreshes",
  "latency_us": [median, p99], "refresh_work_us": [median, p99]}}`: the arm's state once
  the bridge has let go of it, the Refresh latencies drawn, and the time each Refresh took
  on the arm's side in this process (the emulated arm's step and its messages, which a real
  arm does in its own hardware).

The stand-in keeps every call in memory for the tests that read them (`Server.log`): it is
for runs of minutes, not hours.
"""

from __future__ import annotations

import atexit
import json
import os
import time
from typing import Any

import numpy as np

SERVE_ENV = "KORTEX_STANDIN_SERVE"
JOURNAL_ENV = "KORTEX_STANDIN_JOURNAL"
TCP_PORT, UDP_PORT = 10000, 10001
CYCLIC = ("Refresh", "RefreshFeedback")


def switches() -> dict[str, Any] | None:
    """The parsed `KORTEX_STANDIN_SERVE`, or None when it is not set."""
    text = os.environ.get(SERVE_ENV)
    if text is None:
        return None
    doc = json.loads(text or "{}")
    if not isinstance(doc, dict):
        raise ValueError(f"{SERVE_ENV}: a JSON object, not {text!r}")
    return doc


def autoserve(ip: str) -> Any:
    """The Server at `ip` made from the environment (module docstring), or None."""
    doc = switches()
    if doc is None:
        return None
    from kinova_torque_ctrl.hardware.emulated_arm import EmulatedKortexArm
    from kinova_torque_ctrl.sim.plant import MujocoPlant
    from kinova_torque_ctrl.sim.plant_config import PlantConfig

    from ._gen3 import Latency
    from ._standin import serve

    plant = MujocoPlant(PlantConfig.from_dict(doc.get("plant", {}), source=SERVE_ENV))
    server = serve(EmulatedKortexArm(plant), ip, TCP_PORT, UDP_PORT)
    if "latency" in doc:
        server.gen3.latency = Latency(**doc["latency"])
    if doc.get("wall_clock"):
        server.gen3.wall_clock = True
    if "users" in doc:
        server.gen3.users = dict(doc["users"])
    path = os.environ.get(JOURNAL_ENV)
    if path:
        Journal(server, path)
    return server


class Journal:
    """The calls and the final state of one served arm, to a file (module docstring)."""

    def __init__(self, server: Any, path: str) -> None:
        self.server = server
        self.file = open(path, "a", buffering=1)  # open until the process exits
        server.observers.append(self.call)
        atexit.register(self.exit)

    def _line(self, doc: dict[str, Any]) -> None:
        self.file.write(json.dumps({"t": time.time(), **doc}) + "\n")

    def call(self, entry: tuple[str, str, str]) -> None:
        client, method, summary = entry
        if method not in CYCLIC:
            self._line({"client": client, "method": method, "summary": summary})

    def exit(self) -> None:
        s = self.server
        lat = np.asarray(s.gen3.latencies) * 1e6
        work = np.asarray(s.refresh_work) * 1e6
        self._line({"exit": {
            "servoing": s.arm.servoing.name,
            "modes": [m.name for m in s.arm.modes],
            "sessions": {str(k): v for k, v in s.sessions.items()},
            "refreshes": len(s.calls("BaseCyclicClient", "Refresh")),
            "latency_us": ([float(np.median(lat)), float(np.percentile(lat, 99))]
                           if lat.size else None),
            "refresh_work_us": ([float(np.median(work)), float(np.percentile(work, 99))]
                                if work.size else None)}})
        self.file.close()
