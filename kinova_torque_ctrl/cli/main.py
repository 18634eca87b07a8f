"""`ktc`: the command line of kinova_torque_ctrl.

Headless (no ROS transport): `experiment`, `study`, `check`, `sweep`, `report`; the compiled
tick: `warmup`; bags: `bag info`, `analyse`, `plot`, `replay`; the ROS graph: `bringup`,
`switch`, `param`, `demo`. Each
command's help names its page of docs/ (README.md lists them).

Errors: a refused input, a bag that cannot be read or written and any error of the
operating system (a missing or unwritable path, a full disk, a file where a folder should
be) end the command with one line `ktc: error: <path>: <reason>` on stderr and exit code 2,
never a traceback. `ktc analyse` of a truncated or damaged bag prints its figures with a
warning (what was read, what was lost) and exits 1.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import sys
from pathlib import Path

import numpy as np

from ..control.config import COMPENSATORS
from ..core.gen3 import NV
from ..core.text import terminal_safe


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="ROS params file (default: config/gen3_sim.yaml)")
    p.add_argument("--out", default="bags", help="folder for the bag (default: bags)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress on stderr (stdout is the same either way)")


def cmd_experiment(a: argparse.Namespace) -> int:
    from ..apps.experiment import RunOptions, run_experiment
    from ..apps.progress import Progress

    prog = Progress("ktc experiment", 1, enabled=not a.quiet)
    name = f"headless_{a.compensator}" if a.compensator else "headless"
    try:
        prog.begin(name)
        res = run_experiment(RunOptions(compensator=a.compensator, payload_kg=a.payload,
                                        periods=a.periods), config=a.config, out_dir=a.out,
                             heartbeat=prog.beat)
        prog.done(f"headless_{res.compensator}", res.rmse_mm)
    finally:
        prog.close()
    if a.json:
        print(json.dumps(res.as_json()))
        return 0
    r = res.rmse_mm
    print(f"{res.compensator} with a {res.payload_kg:g} kg payload: RMSE over the tracking "
          f"phase x {r['x']:.1f} mm, y {r['y']:.1f} mm, z {r['z']:.1f} mm; "
          f"max error {res.max_error_mm:.1f} mm")
    print(f"  {res.sim_time_s:.1f} s simulated in {res.wall_time_s:.1f} s "
          f"({res.sim_time_s / res.wall_time_s:.1f}x real time); fallbacks {res.fallbacks}, "
          f"QP failures {res.qp_failures}, saturated ticks {res.saturated_ticks}")
    print(f"  bag: {res.bag}")
    return 0


def cmd_study(a: argparse.Namespace) -> int:
    from ..apps.progress import Progress
    from ..apps.study import format_table, run_study

    rows = run_study(config=a.config, out_dir=a.out, periods=a.periods, jobs=a.jobs,
                     progress=lambda n: Progress("ktc study", n, enabled=not a.quiet))
    if a.json:
        print(json.dumps([{**res, "name": r.name, "paper_rmse_mm": r.paper_rmse_mm}
                          for r, res in rows]))
        return 0
    print("Section V reproduced headless on the MuJoCo plant (RMSE over the tracking phase)\n")
    print(format_table(rows))
    for r, res in rows:
        print(f"  {r.name}: {res['bag']}")
    return 0


def cmd_sweep(a: argparse.Namespace) -> int:
    from ..apps.progress import Progress
    from ..apps.sweep import run_sweep
    from ..apps.sweep_file import CHECK_NOTE_RUNS, load_sweep
    from ..apps.sweep_rows import format_summary
    from ..core.paths import bags_dir

    out = Path(a.out) if a.out is not None else bags_dir() / Path(a.file).stem

    def skipped(n: int, total: int) -> None:
        if n and not a.quiet:
            print(f"ktc sweep: {n} of {total} runs already done in {out}, skipped "
                  "(--force runs them again)", file=sys.stderr)

    sweep = load_sweep(a.file, a.max_runs)  # refused by its size before it is expanded
    if len(sweep.runs) >= CHECK_NOTE_RUNS and not a.quiet:  # the check is not instant
        print(f"ktc sweep: checking the {len(sweep.runs)} runs' configs before the first "
              "starts", file=sys.stderr, flush=True)
    res = run_sweep(sweep, out, jobs=a.jobs, scheduler=a.scheduler, force=a.force,
                    progress=lambda n: Progress("ktc sweep", n, enabled=not a.quiet),
                    on_skip=skipped)
    print(terminal_safe(format_summary(res.rows)))
    print(f"\n{len(res.rows)} runs ({res.ran} run now, {res.skipped} already done); "
          f"summary: {res.out_dir / 'summary.csv'}, {res.out_dir / 'summary.json'}")
    if res.failed:
        error(f"{len(res.failed)} of {len(res.rows)} runs failed (their errors are in the "
              "table and their rows)")
        return 1
    return 0


def cmd_report(a: argparse.Namespace) -> int:
    from ..apps.report import write_report

    figures = [f for f in a.figures.split(",") if f] if a.figures else None
    page = write_report(a.study_dir, out=a.out, force=a.force, figures=figures)
    print(page)
    return 0


def cmd_check(a: argparse.Namespace) -> int:
    """The model and plant cross-check, for a person to read."""
    from ..core.gen3 import HOME_Q
    from ..model import RobotModel
    from ..sim.plant import MujocoPlant
    from ..sim.plant_config import PlantConfig

    model = RobotModel()
    plant = MujocoPlant(PlantConfig.ideal())
    rng = np.random.default_rng(0)
    worst_m = worst_b = 0.0
    for _ in range(100):
        q = rng.uniform(-2.0, 2.0, NV)
        qd = rng.uniform(-1, 1, NV)
        plant.reset(q, qd)
        d = model.dynamics(q, qd)
        worst_m = max(worst_m, np.abs(plant.mass_matrix() - d.M).max() / np.abs(d.M).max())
        b = d.C @ qd + d.g
        worst_b = max(worst_b, np.abs(plant.bias_forces() - b).max() / np.abs(b).max())
    q = np.array(HOME_Q)
    print(f"model: {model.urdf}")
    print(f"  total mass {model.total_mass:.4f} kg, {NV} joints, tool frame at home "
          f"{np.round(model.tool_position(q), 4).tolist()} m")
    print(f"  effort limits {model.limits.effort.tolist()} N m")
    print("MuJoCo plant (every extra off) against Pinocchio, 100 random states:")
    print(f"  mass matrix max relative difference {worst_m:.1e}")
    print(f"  bias forces C q̇ + g max relative difference {worst_b:.1e}")
    return 0 if max(worst_m, worst_b) < 1e-6 else 1


def cmd_warmup(a: argparse.Namespace) -> int:
    """Compile the controller tick's kernels (or find them in the cache), and say where the
    cache is: no node compiles at its start."""
    from ..control import tick_kernels

    n = tick_kernels.warmup()
    print(f"the compiled tick: {len(tick_kernels.KERNELS)} kernels, {n['compiled']} "
          f"signature(s) compiled now, {n['hits']} loaded from the cache")
    for where in tick_kernels.cache_locations():
        print(f"  cache: {where}")
    return 0


def cmd_bag_info(a: argparse.Namespace) -> int:
    """`ros2 bag info`'s lines and the run the bag describes (its custom_data); --json: all
    of it as one JSON object; --parameters: the run's effective parameters as YAML."""
    from ..apps.run_description import bag_info_json, bag_info_text, bag_parameters
    from ..bag import bag_info

    info = bag_info(a.bag)
    if a.json:
        print(json.dumps(bag_info_json(info), indent=2))
    elif a.parameters:
        from ..core.params_yaml import dumps_yaml

        sys.stdout.write(terminal_safe(dumps_yaml(bag_parameters(info))))
    else:
        print(terminal_safe(bag_info_text(info)))
    return 0


def cmd_analyse(a: argparse.Namespace) -> int:
    """Each bag in turn: a bag that cannot be analysed is one error line, the others go on.
    --table lays the analysed bags out as Tables I and II; --plots DIR writes the figures of
    all of them (one folder a table when they span both). Exit 2 if any could not be
    analysed, else 1 if any was damaged (warned), else 0."""
    from ..apps.analysis import analyse_bag
    from ..apps.analysis_result import csv_text
    from ..bag import BagError

    if a.window is not None:
        from ..apps.analysis import parse_window

        try:  # a value that is no window: one error, before any bag is read
            parse_window(a.window)
        except ValueError as exc:
            error(str(exc))
            return 2
    if a.spectrum:
        return cmd_spectrum(a)
    if a.out is not None:  # not silently ignored
        error("--out: only with --spectrum (the figures of --plots go to its DIR)")
        return 2
    if a.plots is not None:
        from ..apps.figures import check_folder

        check_folder(a.plots)  # a file where the folder should be: refused before any work
    out = []
    failed = False
    for path in a.bags:
        try:
            r = analyse_bag(path, whole_run=a.whole_run, window=a.window)
        except BagError as exc:
            error(str(exc))
            failed = True
            continue
        except OSError as exc:  # whatever the reader did not turn into a BagError
            error(os_error_text(exc, of=path))
            failed = True
            continue
        out.append(r)
        if not (a.json or a.csv):
            print(terminal_safe(r.text()), flush=True)
            for w in r.warnings:
                print(terminal_safe(f"  warning: {w}"))
    rows = None
    if a.table:
        from ..apps.paper_table import format_table, table_csv, table_rows

        rows = table_rows(out)
    if a.json:
        items = [r.as_json() for r in out]
        if rows is not None:
            print(json.dumps({"bags": items, "table": [t.as_json() for t in rows]}))
        else:
            print(json.dumps(items))
    elif a.csv:
        sys.stdout.write(terminal_safe(table_csv(rows) if rows is not None else csv_text(out)))
    elif rows is not None and rows:
        print()
        print(terminal_safe(format_table(rows)))
    if a.plots is not None and out:
        from ..apps.figures import write_grouped

        for p in write_grouped(out, rows, a.plots, overwrite=a.force):
            print(f"figure: {p}", file=sys.stderr if (a.json or a.csv) else sys.stdout)
    return 2 if failed else (1 if any(r.warnings for r in out) else 0)


def cmd_spectrum(a: argparse.Namespace) -> int:
    """`ktc analyse BAG... --spectrum`: per bag the multisine's transfers against eqs. 7 and
    12 (`apps.spectrum`), a table on stdout (--json: one object a bag) and a figure
    `<bag stem>.spectrum.png` beside the bag or in --out DIR (an existing one is replaced only
    with --force). A bag that cannot be analysed is one error line, the others go on (exit 2)."""
    from ..apps.spectrum import analyse_spectrum, spectrum_figure
    from ..bag import BagError
    from ..core.fields import ConfigError

    if a.csv or a.table or a.plots is not None:
        error("--spectrum: not with --csv, --table or --plots (its own table and figure)")
        return 2
    window = None
    if a.window is not None:
        from ..apps.analysis import parse_window

        window = parse_window(a.window)  # checked by cmd_analyse already
    if a.out is not None:
        from ..apps.figures import check_folder

        check_folder(a.out)
    failed = False
    items = []
    for path in a.bags:
        try:
            sp = analyse_spectrum(path, window=window)
            folder = Path(a.out) if a.out is not None else Path(path).parent
            folder.mkdir(parents=True, exist_ok=True)
            fig = spectrum_figure([sp], folder / f"{Path(path).stem}.spectrum.png",
                                  overwrite=a.force)
        except (BagError, ConfigError) as exc:
            error(str(exc))
            failed = True
            continue
        except OSError as exc:  # an existing figure, an unwritable folder, ...
            error(os_error_text(exc, of=path))
            failed = True
            continue
        if a.json:
            items.append({**sp.as_json(), "figure": str(fig)})
        else:
            print(terminal_safe(sp.text()), flush=True)
            print(f"figure: {fig}")
    if a.json:
        print(json.dumps(items))
    return 2 if failed else 0


def cmd_plot(a: argparse.Namespace) -> int:
    """A PNG beside each bag; an existing one is replaced only with --force. A bag that
    cannot be plotted is one error line and the others go on (exit 2, as `analyse`)."""
    from ..apps.analysis import analyse_bag, plot_bag
    from ..bag import BagError

    warned = failed = False
    for path in a.bags:
        try:
            r = analyse_bag(path, whole_run=a.whole_run, window=a.window)
            print(plot_bag(path, overwrite=a.force, analysis=r))
        except BagError as exc:
            error(str(exc))
            failed = True
            continue
        except OSError as exc:  # an existing PNG, an unwritable folder, ...
            error(os_error_text(exc, of=path))
            failed = True
            continue
        for w in r.warnings:
            print(terminal_safe(f"  warning: {w}"))
        warned = warned or bool(r.warnings)
    return 2 if failed else (1 if warned else 0)


def cmd_replay(a: argparse.Namespace) -> int:
    """A bag published again with its timing and /clock (rclpy imported only here)."""
    from ..nodes.bag_replay import run_replay

    return run_replay(a)


def _ros(name: str):
    """The subcommands that start or talk to a ROS graph (rclpy imported only for them)."""
    def run(a: argparse.Namespace) -> int:
        if name == "demo_main":
            from .demo import demo_main

            return demo_main(a.rest)
        from . import ros_commands as ros_cli

        return int(getattr(ros_cli, name)(a.rest) or 0)
    return run


ROS_COMMANDS = ("bringup", "switch", "param", "demo")


def build_parser() -> argparse.ArgumentParser:
    from ..apps.sweep_file import DEFAULT_MAX_RUNS

    p = argparse.ArgumentParser(prog="ktc", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("experiment", help="section V's protocol, headless, one compensator "
                                           "(docs/simulation.md)")
    e.add_argument("--compensator", choices=COMPENSATORS, default=None)
    e.add_argument("--payload", type=float, default=None, metavar="KG")
    e.add_argument("--periods", type=int, default=None, metavar="N")
    e.add_argument("--json", action="store_true")
    _add_run_args(e)
    e.set_defaults(func=cmd_experiment)

    s = sub.add_parser("study", help="the paper's matrix headless, beside Tables I and II "
                                      "(docs/results.md)")
    s.add_argument("--periods", type=int, default=None)
    s.add_argument("--jobs", type=int, default=None, help="parallel runs (default: cores)")
    s.add_argument("--json", action="store_true")
    _add_run_args(s)
    s.set_defaults(func=cmd_study)

    sw = sub.add_parser("sweep", help="a grid or list of headless runs from a YAML file, "
                                      "in parallel, resumable (docs/sweeps.md)")
    sw.add_argument("file", help="the sweep file (e.g. config/studies/paper.yaml)")
    sw.add_argument("--out", default=None, metavar="DIR",
                    help="folder for the runs' rows, bags and summary (default: "
                         "bags/<the file's name>, e.g. bags/paper)")
    sw.add_argument("--jobs", type=int, default=None, metavar="N",
                    help="worker processes (default: from the cores and the runs; 1: serial)")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run on this Dask distributed scheduler instead (tcp://host:8786)")
    resume = sw.add_mutually_exclusive_group()
    resume.add_argument("--resume", action="store_true", default=True,
                        help="skip the runs already done in DIR (the default)")
    resume.add_argument("--force", action="store_true",
                        help="run every run again (new bags beside the old)")
    sw.add_argument("--max-runs", type=int, default=DEFAULT_MAX_RUNS, metavar="N",
                    help="refuse a sweep of more runs, before its grid is expanded "
                         f"(default {DEFAULT_MAX_RUNS})")
    sw.add_argument("--quiet", action="store_true", help="no progress on stderr")
    sw.set_defaults(func=cmd_sweep)

    rep = sub.add_parser("report", help="one Markdown page of a sweep: table, figures, "
                                        "robustness map (docs/sweeps.md)")
    rep.add_argument("study_dir", type=Path, help="a `ktc sweep --out` folder")
    rep.add_argument("--out", type=Path, default=None, metavar="FILE.md",
                     help="the page (default: STUDY_DIR/report.md; figures beside it)")
    rep.add_argument("--force", action="store_true", help="replace an existing page")
    rep.add_argument("--figures", default=None, metavar="NAMES",
                     help="only these per-run figures, e.g. path,error (default: all, and "
                          "the runs overlaid)")
    rep.set_defaults(func=cmd_report)

    c = sub.add_parser("check", help="the model against the MuJoCo plant, a cross-check "
                                     "(docs/simulation.md)")
    c.set_defaults(func=cmd_check)

    w = sub.add_parser("warmup", help="compile the controller tick's kernels into their cache; "
                                      "make venv runs it (docs/benchmarks.md)")
    w.set_defaults(func=cmd_warmup)

    b = sub.add_parser("bag", help="bag tools: info (docs/analysis.md)")
    bsub = b.add_subparsers(dest="bag_command", required=True)
    bi = bsub.add_parser("info", help="topics, types, counts, duration, the run it records "
                                          "(docs/analysis.md)")
    bi.add_argument("bag", help="an .mcap file, or a bag folder holding one")
    bfmt = bi.add_mutually_exclusive_group()
    bfmt.add_argument("--json", action="store_true",
                      help="everything as one JSON object, the custom data included")
    bfmt.add_argument("--parameters", action="store_true",
                      help="the run's effective parameters (ktc.parameters) as YAML")
    bi.set_defaults(func=cmd_bag_info)

    an = sub.add_parser("analyse", aliases=["analyze"],
                        help="RMSE, max error, torques, timing and spectra from "
                             "recorded bags (docs/analysis.md)")
    an.add_argument("bags", nargs="+")
    span = an.add_mutually_exclusive_group()
    span.add_argument("--whole-run", action="store_true",
                      help="measure the whole run (default: the tracking phase)")
    span.add_argument("--window", metavar="START:END", default=None,
                      help="measure [START, END) s of the bag's stamps (checked against "
                           "each bag's time span; a negative START: --window=-1:2)")
    fmt = an.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="a JSON list, one object a bag")
    fmt.add_argument("--csv", action="store_true",
                     help="CSV: a header, then one row a bag (per-axis RMSE and max error "
                          "in mm, samples, per-joint torque RMS and peak in N m, timing, "
                          "energy, residual); with --table, the table's rows")
    an.add_argument("--table", action="store_true",
                    help="lay the bags out as Tables I and II (rows by compensator and "
                         "payload, from each bag's metadata), the paper's RMSE beside")
    an.add_argument("--plots", metavar="DIR", type=Path, default=None,
                    help="write the figures (PNG and SVG: path, error, torque, residual, "
                         "energy) of all the bags into DIR, one folder a table when they "
                         "span both")
    an.add_argument("--force", action="store_true", help="replace existing figures")
    an.add_argument("--spectrum", action="store_true",
                    help="a multisine run's spectra: u_r/u_d against eq. 7 and s/u_d against "
                         "the closed loop per line (a table), and a Bode figure "
                         "<bag>.spectrum.png beside the bag or in --out (--window: its "
                         "span; --json: one object a bag)")
    an.add_argument("--out", metavar="DIR", type=Path, default=None,
                    help="with --spectrum: the folder for the figures (default: beside "
                         "each bag)")
    an.set_defaults(func=cmd_analyse)

    pl = sub.add_parser("plot", help="y–z path and error plots, a PNG beside each bag "
                                    "(docs/analysis.md)")
    pl.add_argument("bags", nargs="+")
    pl.add_argument("--force", action="store_true", help="replace an existing PNG")
    pspan = pl.add_mutually_exclusive_group()
    pspan.add_argument("--whole-run", action="store_true",
                       help="plot the whole run (default: the tracking phase)")
    pspan.add_argument("--window", metavar="START:END", default=None,
                       help="plot [START, END) s of the bag's stamps")
    pl.set_defaults(func=cmd_plot)

    from ..apps.replay_schedule import add_arguments as add_replay_arguments

    rp = sub.add_parser("replay", help="publish a bag again with its timing and /clock "
                                      "(docs/analysis.md)")
    add_replay_arguments(rp)
    rp.set_defaults(func=cmd_replay)

    for name, helptext in (("bringup", "start the ROS graph: sim or Kortex bridge, QP, inner "
                                       "loop, recorder (docs/simulation.md)"),
                           ("switch", "switch the running inner loop: ktc switch ET "
                                      "(docs/tuning.md)"),
                           ("param", "a node's parameters: ktc param list|get|set|describe|"
                                     "dump|load NODE ..., reference (docs/tuning.md)"),
                           ("demo", "the paper's study through the ROS graph, from its bags "
                                    "(docs/results.md)")):
        r = sub.add_parser(name, help=helptext, add_help=False)
        r.add_argument("rest", nargs=argparse.REMAINDER)
        r.set_defaults(func=_ros(f"{name}_main"))
    return p


def error(text: str) -> None:
    """One line on stderr: `ktc: error: <text>` (terminal-safe: it may quote a bag)."""
    print(f"ktc: error: {terminal_safe(' '.join(text.split()), keep='')}", file=sys.stderr,
          flush=True)


def os_error_text(exc: OSError, of: object = None) -> str:
    """`<path>: <reason>` of an operating-system error (both paths for a rename or a copy;
    `of`, e.g. the bag being read, when the error names no path)."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.errno == errno.ENOSPC:
        reason = "no space left on device"
    paths = [str(p) for p in (exc.filename, exc.filename2) if p is not None]
    if not exc.filename and of is not None:
        paths = [str(of), *paths]
    return ": ".join([*paths, reason])


def main(argv: list[str] | None = None) -> int:
    from ..bag import BagError
    from ..core.fields import ConfigError
    from ..model import ModelError
    from ..sim.plant_config import PlantConfigError

    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ROS_COMMANDS:
        # These parse their own options (argparse.REMAINDER would refuse a leading --flag).
        args = argparse.Namespace(func=_ros(f"{argv[0]}_main"), rest=argv[1:])
    else:
        args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BagError as exc:
        error(str(exc))
        return 2
    except (ConfigError, ModelError, PlantConfigError) as exc:
        print(f"ktc: error: {terminal_safe(exc)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `ktc bag info x | head`: the reader left; nothing to say
        try:  # and no second error when Python flushes stdout at exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 1
    except OSError as exc:
        error(os_error_text(exc))
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
