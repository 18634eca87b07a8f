"""`make demo` / `ktc demo`: the paper's study through the ROS graph.

Each run of config/study.yaml starts the graph (sim bridge, task QP, inner loop, recorder)
as separate processes in lockstep, records it to bags/, and the table is then read back
from the bags alone (`analysis.analyse_bag`, each bag's case from its metadata:
`paper_table`), beside Tables I and II. The figures of the bags (the paper's Figs. 1–6 and
the torques, residual and energy) are written beside them, in a new
`figures_<YYYYmmdd_HHMMSS>` folder a demo, and the folder is printed.

In lockstep the bridge's watchdog counts the steps the graph failed to answer (sim time), so
a slow tick on a busy machine changes nothing and every run is the deterministic one; a step
that was not answered (a node died: `dead_graph_timeout` of wall time without an answer)
would be reported.
"""

from __future__ import annotations

import argparse
import math
import re
import tempfile
import time
from pathlib import Path
from typing import Any

from ..bag import bag_info, check_bag_dir
from ..core.config import load_setup
from .analysis import BagAnalysis, analyse_bag
from .bringup import Graph, GraphOptions
from .figures import write_grouped
from .paper_table import format_table, table_rows
from .study import load_study


def demo_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="ktc demo", description=__doc__)
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--periods", type=int, default=None, help="circles per run (default 2)")
    p.add_argument("--bag-dir", type=Path, default=Path("bags"))
    a = p.parse_args(argv)
    check_bag_dir(a.bag_dir)  # a file or an unwritable folder: refused before any graph runs
    results: list[BagAnalysis] = []
    wall0 = time.monotonic()
    sim_total = 0.0
    for run in load_study():
        inner: dict[str, Any] = {"compensator": run.compensator}
        if run.pf:
            inner["pf"] = run.pf
        if run.et_lambda is not None:
            inner["et"] = {"lambda": run.et_lambda}
        qp: dict[str, Any] = {}
        if a.periods is not None:
            qp = {"reference": {"periods": a.periods}}
        setup = load_setup(a.config, {"inner_loop": inner, "task_qp": qp})
        ref = setup.reference
        duration = (ref.settle_time + ref.approach_time + ref.ramp_time
                    + ref.periods * 2 * math.pi / ref.omega + 0.05)
        said: list[str] = []  # what the graph says about its processes: shown on a failure
        with tempfile.TemporaryDirectory(prefix="ktc_demo_") as logs:
            graph = Graph(GraphOptions(
                config=a.config, compensator=run.compensator, payload=run.payload_kg,
                duration=duration, stepping="lockstep", record=True, bag_dir=a.bag_dir,
                bag_name=run.name,
                params={"inner_loop": inner, "task_qp": qp},
                log_dir=Path(logs)), log=said.append)
            print(f"{run.name}: {run.row} ({run.payload_kg:g} kg), {duration:.1f} s in "
                  "lockstep ...", flush=True)
            t0 = time.monotonic()
            code = graph.run()
            wall = time.monotonic() - t0
            summary = graph.log_path("sim_bridge").read_text(errors="replace")
            held = re.search(r"(\d+) ticks \(\d+ commanded, (\d+) held, (\d+) unanswered\)",
                             summary)
            if held and int(held.group(2)) + int(held.group(3)) > 0:
                # The graph stopped answering: the run is no longer the deterministic one.
                print(f"  warning: {held.group(2)} held and {held.group(3)} unanswered of "
                      f"{held.group(1)} steps (a node stopped answering): this row is not "
                      "the deterministic lockstep run")
            finished = (graph.procs["sim_bridge"].returncode == 0 and "reached" in summary
                        and graph.bag is not None and graph.bag.exists()
                        and bag_info(graph.bag).complete)
            if finished and code != 0:
                # The run and its bag are whole; a node was slow to exit afterwards (rclpy's
                # teardown can hang): say so, and keep the row.
                trouble = [x for x in said if not x.startswith(("bag:", "sim_bridge stopped"))]
                print("  warning: " + ("; ".join(trouble) or f"the graph exited {code}"))
            if not finished:
                for log in sorted(Path(logs).glob("*.log")):
                    print(f"--- {log.name}\n{log.read_text()[-2000:]}")
                print("\n".join(said))
                print(f"ktc demo: the graph of {run.name} failed (exit {code})")
                return 1
        assert graph.bag is not None  # `finished` checked it
        res = analyse_bag(graph.bag)
        for w in res.warnings:
            print(f"  warning: {w}")
        sim_total += duration
        print(f"  {wall:.1f} s wall ({duration / wall:.2f}x real time), bag {graph.bag}")
        results.append(res)
    rows = table_rows(results)
    print("\nSection V through the ROS graph (lockstep), RMSE read back from the bags\n")
    print(format_table(rows))
    figures = a.bag_dir / time.strftime("figures_%Y%m%d_%H%M%S")
    written = write_grouped(results, rows, figures)
    print(f"{len(written)} figures (PNG and SVG) in {figures}: `ktc analyse "
          f"{a.bag_dir}/*.mcap --table --plots DIR` makes them again")
    print(f"{sim_total:.0f} s simulated in {time.monotonic() - wall0:.0f} s")
    return 0
