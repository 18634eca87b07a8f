"""`make demo` / `ktc demo`: the paper's study through the ROS graph.

Each run of config/study.yaml starts the graph (sim bridge, task QP, inner loop, recorder)
as separate processes in lockstep (`--single-loop`: the task QP and the inner loop in the
bridge's process, `nodes.single_loop`), records it to bags/, and the table is then read back
from the bags alone (`analysis.analyse_bag`, each bag's case from its metadata:
`paper_table`), beside Tables I and II. The figures of the bags (the paper's Figs. 1–6 and
the torques, residual and energy) are written beside them, in a new
`figures_<YYYYmmdd_HHMMSS>` folder a demo, and the folder is printed.

In lockstep the bridge's watchdog counts the steps the graph failed to answer (sim time), so
a slow tick on a busy machine changes nothing and every run is the deterministic one; a step
that was not answered (a node died: `dead_graph_timeout` of wall time without an answer)
would be reported.

Progress (`apps.progress`) goes to stderr, stdout unchanged: a line as each run ends (its
RMSE read back from its bag) and, within a run, the sim time its bag has reached
(`BagClock`); a bar on a terminal; --quiet for none.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import struct
import tempfile
import time
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode

from ..apps.analysis import analyse_bag
from ..apps.analysis_result import BagAnalysis
from ..apps.config import load_setup
from ..apps.figures import write_grouped
from ..apps.paper_table import format_table, table_rows
from ..apps.progress import Progress
from ..apps.study import StudyRun, load_study
from ..bag import bag_info, check_bag_dir
from .bringup.plan import GraphOptions
from .bringup.supervisor import Graph

_RECORD_HEAD = struct.Struct("<BQ")  # MCAP record: opcode u8, content length u64 (LE)
_CHUNK_TIMES = struct.Struct("<QQ")  # a Chunk's message_start_time, message_end_time (ns)


class BagClock:
    """The sim time a graph's bag still being written has reached, from its complete chunks.

    MCAP (its spec, "Records"): after the 8-byte magic each record is an opcode (u8), a
    content length (u64, little-endian) and the content; a Chunk's content begins with the
    message_start_time and message_end_time (u64 ns) of the messages in it. The recorder
    puts each chunk on disk whole when it is full (`bag.writer`) and logs in the graph's sim
    time, from 0 at the plant's start (`nodes.recorder`, time base "sim"); the latest chunk
    end is the sim time recorded so far. Before the first /clock a message is logged at its
    own stamp, which for a node's parameter events is the wall clock (some 1.7e9 s): a chunk
    ending past `horizon_s` is such a chunk, not a sim time, and is passed over. Each call
    reads only the record headers written since the last (17 bytes a record, 16 more a
    chunk), never a chunk's data: cheap beside the graph, however large the bag grows."""

    def __init__(self, path: Path, horizon_s: float) -> None:
        self.path = path
        self.horizon_ns = int(horizon_s * 1e9)
        self.offset = 8  # past the magic
        self.last_ns: int | None = None

    def reached_s(self) -> float | None:
        """Seconds of sim time in the bag's complete chunks (None: no chunk yet)."""
        try:
            f = open(self.path, "rb")
        except OSError:  # not created yet
            return None
        with f:
            size = os.fstat(f.fileno()).st_size
            while self.offset + _RECORD_HEAD.size <= size:
                f.seek(self.offset)
                opcode, length = _RECORD_HEAD.unpack(f.read(_RECORD_HEAD.size))
                end = self.offset + _RECORD_HEAD.size + length
                if end > size:
                    break  # the record is still being written
                if opcode == Opcode.CHUNK and length >= _CHUNK_TIMES.size:
                    _, end_ns = _CHUNK_TIMES.unpack(f.read(_CHUNK_TIMES.size))
                    if end_ns <= self.horizon_ns:
                        self.last_ns = max(end_ns, self.last_ns or 0)
                self.offset = end
        return None if self.last_ns is None else self.last_ns * 1e-9


def _plan(run: StudyRun, config: Path | None, periods: int | None
          ) -> tuple[dict[str, Any], dict[str, Any], float]:
    """A study run's inner-loop and task-QP overrides, and its graph's duration (s of sim
    time: the protocol, and 50 ms for the last tick to be recorded)."""
    inner: dict[str, Any] = {"compensator": run.compensator}
    if run.pf:
        inner["pf"] = run.pf
    if run.et_lambda is not None:
        inner["et"] = {"lambda": run.et_lambda}
    qp: dict[str, Any] = {}
    if periods is not None:
        qp = {"reference": {"periods": periods}}
    ref = load_setup(config, {"inner_loop": inner, "task_qp": qp}).reference
    duration = (ref.settle_time + ref.approach_time + ref.ramp_time
                + ref.periods * 2 * math.pi / ref.omega + 0.05)
    return inner, qp, duration


def demo_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="ktc demo", description=__doc__)
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--periods", type=int, default=None, help="circles per run (default 2)")
    p.add_argument("--bag-dir", type=Path, default=Path("bags"))
    p.add_argument("--quiet", action="store_true",
                   help="no progress on stderr (stdout is the same either way)")
    p.add_argument("--single-loop", action="store_true",
                   help="each run's task QP and inner loop in the sim bridge's cycle (the "
                        "same table: a lockstep single loop is the headless run)")
    a = p.parse_args(argv)
    check_bag_dir(a.bag_dir)  # a file or an unwritable folder: refused before any graph runs
    runs = load_study()
    plans = [_plan(run, a.config, a.periods) for run in runs]
    # Runs weighed by their sim seconds: the ETA of a long run is not that of a short one.
    prog = Progress("ktc demo", len(runs), weights=[d for _, _, d in plans],
                    enabled=not a.quiet)
    try:
        return _run_all(a, runs, plans, prog)
    finally:
        prog.close()


def _run_all(a: argparse.Namespace, runs: list[StudyRun],
             plans: list[tuple[dict[str, Any], dict[str, Any], float]], prog: Progress
             ) -> int:
    """Each run's graph in turn, then the table from the bags (stdout), progress on
    `prog`."""
    def say(*args: Any, **kw: Any) -> None:
        """print, to stdout as ever; a terminal's progress bar taken off its line first."""
        prog.clear()
        print(*args, **kw)

    results: list[BagAnalysis] = []
    wall0 = time.monotonic()
    sim_total = 0.0
    for i, (run, (inner, qp, duration)) in enumerate(zip(runs, plans, strict=True)):
        said: list[str] = []  # what the graph says about its processes: shown on a failure
        with tempfile.TemporaryDirectory(prefix="ktc_demo_") as logs:
            graph = Graph(GraphOptions(
                config=a.config, compensator=run.compensator, payload=run.payload_kg,
                duration=duration, stepping="lockstep", record=True, bag_dir=a.bag_dir,
                bag_name=run.name,
                params={"inner_loop": inner, "task_qp": qp},
                log_dir=Path(logs), single_loop=a.single_loop), log=said.append)
            say(f"{run.name}: {run.row} ({run.payload_kg:g} kg), {duration:.1f} s in "
                "lockstep ...", flush=True)
            prog.begin(run.name, index=i)
            t0 = time.monotonic()
            assert graph.bag is not None  # record=True: the graph names its bag up front
            clock = BagClock(graph.bag, horizon_s=10 * duration)

            def reached(clock: BagClock = clock, duration: float = duration
                        ) -> tuple[float, float] | None:
                got = clock.reached_s()
                return None if got is None else (min(got, duration), duration)

            with prog.ticking(1.0, probe=reached):
                code = graph.run()
            wall = time.monotonic() - t0
            summary = graph.log_path("sim_bridge").read_text(errors="replace")
            held = re.search(r"(\d+) ticks \(\d+ commanded, (\d+) held, (\d+) unanswered\)",
                             summary)
            if held and int(held.group(2)) + int(held.group(3)) > 0:
                # The graph stopped answering: the run is no longer the deterministic one.
                say(f"  warning: {held.group(2)} held and {held.group(3)} unanswered of "
                    f"{held.group(1)} steps (a node stopped answering): this row is not "
                    "the deterministic lockstep run")
            finished = (graph.procs["sim_bridge"].returncode == 0 and "reached" in summary
                        and graph.bag is not None and graph.bag.exists()
                        and bag_info(graph.bag).complete)
            if finished and code != 0:
                # The run and its bag are whole; a node was slow to exit afterwards (rclpy's
                # teardown can hang): say so, and keep the row.
                trouble = [x for x in said if not x.startswith(("bag:", "sim_bridge stopped"))]
                say("  warning: " + ("; ".join(trouble) or f"the graph exited {code}"))
            if not finished:
                for log in sorted(Path(logs).glob("*.log")):
                    say(f"--- {log.name}\n{log.read_text()[-2000:]}")
                say("\n".join(said))
                say(f"ktc demo: the graph of {run.name} failed (exit {code})")
                return 1
        assert graph.bag is not None  # `finished` checked it
        res = analyse_bag(graph.bag)
        for w in res.warnings:
            say(f"  warning: {w}")
        sim_total += duration
        say(f"  {wall:.1f} s wall ({duration / wall:.2f}x real time), bag {graph.bag}")
        prog.done(run.name, res.rmse_mm, index=i)
        results.append(res)
    rows = table_rows(results)
    say("\nSection V through the ROS graph (lockstep), RMSE read back from the bags\n")
    say(format_table(rows))
    figures = a.bag_dir / time.strftime("figures_%Y%m%d_%H%M%S")
    written = write_grouped(results, rows, figures)
    say(f"{len(written)} figures (PNG and SVG) in {figures}: `ktc analyse "
        f"{a.bag_dir}/*.mcap --table --plots DIR` makes them again")
    say(f"{sim_total:.0f} s simulated in {time.monotonic() - wall0:.0f} s")
    return 0
