"""Throughput and memory of ``analyse_bag``'s streaming pass (print-only benchmark, not a test).

Writes graph-like bags of S, 2S and 4S seconds at 1 kHz (per tick /clock, /joint_states,
/commanded_acceleration, /task/reference, /task/state, /effort_command,
/inner_loop/external_joint_torques, /inner_loop/diagnostics: 8 messages, as the recorder's
bags; plus /task/phase settle at 0, track at 1 s, done at S - 0.5 s) through ``BagWriter``
(zstd chunks, its default) and the fixed-layout CDR encoders of ``interfaces.wire``. Then,
each in a fresh child process (this file in a hidden mode, so the peak RSS is the child's
alone; the floor is its RSS right after the imports), per bag:

- ``analyse_bag(path)``: messages/s (all the bag's messages / wall time), peak RSS − floor;
- baseline 1: ``read_messages(path, decode=False)`` to the end (our reader alone);
- baseline 2: the mcap library's own ``make_reader(f).iter_messages()`` (zstd too).

It prints a table, an extrapolation to one hour at 1 kHz (28.8 M messages) and the aim
(>= 200,000 messages/s analysed, peak < 200 MB) beside it.

    python benchmarks/bench_analysis.py [S]     # S seconds, default 30
"""

from __future__ import annotations

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "41")

import itertools
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from kinova_torque_ctrl.bag import BEST_EFFORT_QOS, BagWriter, QosProfile
from kinova_torque_ctrl.bag.cdr import serialize
from kinova_torque_ctrl.interfaces import messages as m
from kinova_torque_ctrl.interfaces import wire

CHILD = "--child"  # hidden mode: python bench_analysis.py --child MODE PATH
MODES = ("analyse", "read", "mcap")
RATE_HZ = 1000
TICK_NS = 1_000_000_000 // RATE_HZ
PER_TICK = 8
HOUR_MESSAGES = 3600 * RATE_HZ * PER_TICK  # 28.8 M
AIM_RATE = 200_000  # messages/s analysed
AIM_PEAK_MB = 200.0
BLOCK = 1000  # ticks computed at once (numpy), so generation is quick and its memory flat

_LATCHED = QosProfile(reliability=m.LATCHED_QOS.reliability,
                      durability=m.LATCHED_QOS.durability, depth=m.LATCHED_QOS.depth)
# The topics of a graph bag (the receive times below follow a tick's publishing order).
_TOPICS = (m.CLOCK, m.JOINT_STATES, m.COMMANDED_ACCELERATION, m.TASK_REFERENCE, m.TASK_PHASE,
           m.TASK_STATE, m.EFFORT_COMMAND, m.EXTERNAL_TORQUES, m.DIAGNOSTICS)


def _rss_mb(kb: int) -> float:
    return kb / 1024.0  # ru_maxrss is in KiB on Linux


# -- generating a bag -------------------------------------------------------------------------
def write_bag(path: Path, seconds: int) -> int:
    """A graph-like bag of `seconds` at 1 kHz; returns its message count."""
    js, eff, ext = wire.JointStateEncoder(), wire.JointStateEncoder(("effort",)), \
        wire.JointStateEncoder(("effort",))
    acc, clk = wire.JointTrajectoryEncoder(), wire.ClockEncoder()
    ref, state = wire.PoseStampedEncoder(m.FRAME), wire.PoseStampedEncoder(m.FRAME)
    diag = wire.Float64ArrayEncoder(m.DIAGNOSTICS_SIZE, m.DIAGNOSTICS_LAYOUT)
    ticks = seconds * RATE_HZ
    phases = {0: "settle", 1 * RATE_HZ: "track", ticks - RATE_HZ // 2: "done"}
    k = np.arange(7)
    count = 0
    with BagWriter(path, overwrite=True) as w:
        for topic in _TOPICS:
            w.add_topic(topic, m.TOPIC_TYPES[topic],
                            _LATCHED if topic in m.LATCHED_TOPICS else BEST_EFFORT_QOS)
        ws = w.write_serialized
        for start in range(0, ticks, BLOCK):
            n = min(BLOCK, ticks - start)
            t = (start + np.arange(n))[:, None] * (TICK_NS * 1e-9)  # (n, 1) s
            q = 0.3 * np.sin(0.5 * t + k)
            qd = 0.15 * np.cos(0.5 * t + k)
            tau = 2.0 * np.sin(0.5 * t + 0.3 * k) + k
            qdd = -0.075 * np.sin(0.5 * t + k)
            u_r = 0.05 * np.cos(t + k)
            p_ref = np.hstack([0.45 + 0.05 * np.cos(t), 0.05 * np.sin(t), 0.4 + 0 * t])
            p = p_ref + 1e-4 * np.sin(7.0 * t + np.arange(3))
            d = np.zeros((n, m.DIAGNOSTICS_SIZE))
            d[:, 2] = m.COMPENSATOR_CODES["PF"]
            d[:, 3] = 0.01 + 0.001 * np.sin(t[:, 0])  # V
            d[:, 4] = 0.002  # sKs
            d[:, 5] = -0.001  # s u_fb
            d[:, 7] = 1.0  # blend
            d[:, 9:16] = 1e-3 * q
            d[:, 16:23] = 0.1 * tau
            d[:, 23:30] = u_r
            d[:, 30] = 1.0  # qp_ok
            d[:, 31] = 1e-3  # qdd_c age, s
            for j in range(n):
                i = start + j
                t_ns = i * TICK_NS
                sec, nsec = divmod(t_ns, 1_000_000_000)
                d[j, 0], d[j, 1] = sec, nsec
                ws(m.CLOCK, clk.encode(t_ns), t_ns)
                ws(m.JOINT_STATES, js.encode(t_ns, q[j], qd[j], tau[j]), t_ns + 20_000)
                ws(m.COMMANDED_ACCELERATION, acc.encode(t_ns, qdd[j]), t_ns + 150_000)
                ws(m.TASK_REFERENCE, ref.encode(t_ns, p_ref[j]), t_ns + 160_000)
                if i in phases:
                    ws(m.TASK_PHASE, serialize(m.phase(t_ns, phases[i])), t_ns + 165_000)
                    count += 1
                ws(m.TASK_STATE, state.encode(t_ns, p[j]), t_ns + 170_000)
                ws(m.EFFORT_COMMAND, eff.encode(t_ns, tau[j]), t_ns + 300_000)
                ws(m.EXTERNAL_TORQUES, ext.encode(t_ns, u_r[j]), t_ns + 310_000)
                ws(m.DIAGNOSTICS, diag.encode(d[j]), t_ns + 320_000)
                count += PER_TICK
    return count


# -- the child: one measurement, alone in its process -----------------------------------------
def child(mode: str, path: str) -> None:
    from mcap.reader import make_reader

    from kinova_torque_ctrl.apps.analysis import analyse_bag
    from kinova_torque_ctrl.bag import read_messages

    floor = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    extra: dict[str, object] = {}
    t0 = time.perf_counter()
    if mode == "analyse":
        res = analyse_bag(path)
        extra = {"samples": res.samples, "rmse_mm": res.rmse_mm, "warnings": res.warnings}
        count = -1
    elif mode == "read":
        count = sum(1 for _ in read_messages(path, decode=False))
    elif mode == "mcap":
        with open(path, "rb") as f:
            count = sum(1 for _ in make_reader(f).iter_messages())
    else:
        raise SystemExit(f"unknown mode {mode!r}")
    dt = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"dt": dt, "count": count, "floor_kb": floor, "peak_kb": peak, **extra}))


def _measure(mode: str, path: Path) -> dict:
    out = subprocess.run([sys.executable, os.path.abspath(__file__), CHILD, mode, str(path)],
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- the parent -------------------------------------------------------------------------------
def main(s: int = 30) -> None:
    load = os.getloadavg()
    print(f"load average at start (1, 5, 15 min): {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"on {os.cpu_count()} cores")
    print(f"bags of {s}, {2 * s}, {4 * s} s at {RATE_HZ} Hz, {PER_TICK} messages a tick "
          "+ /task/phase; BagWriter default compression (zstd); each figure in a fresh process")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seconds in (s, 2 * s, 4 * s):
            path = Path(tmp) / f"bench_{seconds}s.mcap"
            t0 = time.perf_counter()
            n = write_bag(path, seconds)
            gen = time.perf_counter() - t0
            size = path.stat().st_size
            r = {mode: _measure(mode, path) for mode in MODES}
            for mode in ("read", "mcap"):
                if r[mode]["count"] != n:
                    print(f"  ! {mode} read {r[mode]['count']} messages, the bag has {n}")
            a = r["analyse"]
            if a.get("warnings"):
                print(f"  ! analyse_bag warnings: {a['warnings']}")
            rows.append((seconds, n, r))
            print(f"  wrote {seconds:4d} s: {n} messages, {size / 1e6:.1f} MB in {gen:.1f} s; "
                  f"analysed {a['samples']} samples, RMSE {a['rmse_mm']} mm")
    print()
    print(f"{'length':>7} {'messages':>9} {'analyse':>11} {'read_msgs':>11} {'mcap':>11} "
          f"{'analyse':>8} {'peak RSS':>9} {'read RSS':>9} {'mcap RSS':>9}")
    print(f"{'s':>7} {'':>9} {'msg/s':>11} {'msg/s':>11} {'msg/s':>11} "
          f"{'s':>8} {'-floor MB':>9} {'-floor MB':>9} {'-floor MB':>9}")
    for seconds, n, r in rows:
        rate = {mode: n / r[mode]["dt"] for mode in MODES}
        over = {mode: _rss_mb(r[mode]["peak_kb"] - r[mode]["floor_kb"]) for mode in MODES}
        print(f"{seconds:7d} {n:9d} {rate['analyse']:11,.0f} {rate['read']:11,.0f} "
              f"{rate['mcap']:11,.0f} {r['analyse']['dt']:8.2f} {over['analyse']:9.1f} "
              f"{over['read']:9.1f} {over['mcap']:9.1f}")
    floors = [_rss_mb(r["analyse"]["floor_kb"]) for _, _, r in rows]
    print(f"(floor: the child's RSS after its imports, {min(floors):.0f}-{max(floors):.0f} MB; "
          "analyse msg/s counts every message of the bag, though it reads 6 of its 9 topics)")
    print("analyse / read_messages: "
          + ", ".join(f"{r['read']['dt'] / r['analyse']['dt']:.2f}" for _, _, r in rows)
          + "; read_messages / mcap: "
          + ", ".join(f"{r['mcap']['dt'] / r['read']['dt']:.2f}" for _, _, r in rows))

    # One hour at 1 kHz: the time at the longest bag's rate, the memory from its growth.
    seconds, n, r = rows[-1]
    rate = n / r["analyse"]["dt"]
    peaks = [_rss_mb(rr["analyse"]["peak_kb"] - rr["analyse"]["floor_kb"]) for _, _, rr in rows]
    growth = [b - a for a, b in itertools.pairwise(peaks)]
    per_doubling = max(0.0, float(np.mean(growth)))
    doublings = float(np.log2(HOUR_MESSAGES / n))
    # Memory that grows with the length (a list of every message) doubles with it: the
    # last doubling's growth is then about the shorter bag's whole peak.
    linear = growth[-1] > 0.5 * max(peaks[-2], 1.0)
    if linear:
        hour_peak = peaks[-1] * HOUR_MESSAGES / n
        how = "it GROWS with the length, about linearly: extrapolated linearly"
    else:
        hour_peak = peaks[-1] + per_doubling * doublings
        how = (f"bounded: {peaks[-1]:.1f} MB + {doublings:.1f} more doublings at "
               f"{per_doubling:+.1f} MB, an upper estimate")
    print()
    print("peak RSS over floor, growth per doubling of the length: "
          + ", ".join(f"{g:+.1f} MB" for g in growth))
    print(f"one hour at 1 kHz ({HOUR_MESSAGES / 1e6:.1f} M messages): "
          f"{HOUR_MESSAGES / rate:.0f} s ({HOUR_MESSAGES / rate / 60:.1f} min) at "
          f"{rate:,.0f} msg/s (the {seconds} s bag's rate); peak ~{hour_peak:.0f} MB over "
          f"the floor ({how})")
    hour_abs = hour_peak + _rss_mb(r["analyse"]["floor_kb"])
    print(f"aim: >= {AIM_RATE:,} msg/s analysed: {rate:,.0f} "
          + (f"met, x{rate / AIM_RATE:.2f}" if rate >= AIM_RATE
             else f"MISSED by {100 * (1 - rate / AIM_RATE):.0f}% (x{rate / AIM_RATE:.2f})"))
    print(f"aim: peak < {AIM_PEAK_MB:.0f} MB: ~{hour_peak:.0f} MB over the floor for an hour "
          f"(~{hour_abs:.0f} MB with it) "
          + (f"met, {AIM_PEAK_MB - hour_peak:.0f} MB to spare over the floor"
             if hour_peak < AIM_PEAK_MB else f"MISSED by {hour_peak - AIM_PEAK_MB:.0f} MB")
          + ("" if hour_abs < AIM_PEAK_MB else "; the whole process is over it"))


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == CHILD:
        child(sys.argv[2], sys.argv[3])
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
