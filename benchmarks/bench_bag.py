"""Throughput of BagWriter (print-only benchmark, not a test).

Writes N JointState messages (7 joints, stamped) through ``BagWriter.write`` (serialise +
write) and through ``write_serialized`` (pre-serialised CDR, what a ``raw=True``
subscription hands the recorder), for each chunk compression, then reads one file back.

    python benchmarks/bench_bag.py [N]
"""

from __future__ import annotations

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "41")

import math
import sys
import tempfile
import time
from pathlib import Path

from sensor_msgs.msg import JointState

from kinova_torque_ctrl.bag import BEST_EFFORT_QOS, BagWriter, read_messages
from kinova_torque_ctrl.bag.cdr import serialize

TOPIC = "/joint_states"


def _msg(i: int, msg: JointState) -> JointState:
    msg.header.stamp.sec = i // 1000
    msg.header.stamp.nanosec = (i % 1000) * 1_000_000
    msg.position = [math.sin(1e-3 * i + k) for k in range(7)]
    msg.velocity = [math.cos(1e-3 * i + k) for k in range(7)]
    msg.effort = [0.1 * k * math.sin(1e-3 * i) for k in range(7)]
    return msg


def _run(path: Path, n: int, compression: str, pre: list[bytes] | None) -> tuple[float, int]:
    msg = JointState()
    msg.name = [f"joint_{k}" for k in range(1, 8)]
    t0 = time.perf_counter()
    with BagWriter(path, compression=compression) as w:
        w.add_topic(TOPIC, "sensor_msgs/msg/JointState", BEST_EFFORT_QOS)
        if pre is None:
            for i in range(n):
                w.write(TOPIC, _msg(i, msg), log_time_ns=i * 1_000_000)
        else:
            for i, data in enumerate(pre):
                w.write_serialized(TOPIC, data, log_time_ns=i * 1_000_000)
    return time.perf_counter() - t0, path.stat().st_size


def main(n: int = 100_000) -> None:
    msg = JointState()
    msg.name = [f"joint_{k}" for k in range(1, 8)]
    pre = [serialize(_msg(i, msg)) for i in range(n)]
    payload = sum(len(p) for p in pre)
    print(f"N = {n} JointState messages, {payload / n:.0f} B each ({payload / 1e6:.1f} MB CDR)")
    with tempfile.TemporaryDirectory() as tmp:
        for compression in ("none", "zstd", "lz4"):
            for label, data in (("write(msg)", None), ("write_serialized", pre)):
                path = Path(tmp) / f"{compression}_{label}.mcap"
                dt, size = _run(path, n, compression, data)
                print(
                    f"{compression:>5} {label:<17} {n / dt:10.0f} msg/s "
                    f"{payload / dt / 1e6:7.1f} MB/s CDR  file {size / 1e6:6.2f} MB"
                )
        path = Path(tmp) / "zstd_write_serialized.mcap"
        t0 = time.perf_counter()
        count = sum(1 for _ in read_messages(path))
        dt = time.perf_counter() - t0
        print(f"read_messages (zstd, decoded): {count / dt:10.0f} msg/s")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100_000)
