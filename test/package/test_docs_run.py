"""The docs' shell blocks, run as a user pastes them (README.md and docs/*.md; test_docs.py
checks the names they use, this file what they do).

Every fenced block names its language, and every shell block (```bash, ```sh, ```console)
carries a marker, an HTML comment on the line just before its fence (not rendered):

    <!-- docs-test: run -->                  run in the graph tier, as written
    <!-- docs-test: run duration=5 -->       ... each `--duration X` as `--duration 5`: a
                                             shorter run (NAME=VALUE: `--NAME X`, or a
                                             command `NAME X`: `sleep=1` for `sleep 5`)
    <!-- docs-test: run KTC_X=1 -->          ... with KTC_X=1 in its environment
    <!-- docs-test: run graph=inner_loop -->  ... while `ktc bringup --only inner_loop` runs:
                                             the running node the page's commands talk to
                                             (one for all such blocks of a page)
    <!-- docs-test: long -->                 as run, but minutes, or too long for `make
                                             test`'s budget: `make docs-test` runs it
    <!-- docs-test: skip REASON -->          not run, and why: a Gen3, a full ROS 2 Jazzy
                                             install (ros2, colcon, rosdep), root, minutes

How a block runs: `bash -e` (a command that fails ends it) in a copy of the repository's
tracked files as the working tree has them, so that what it writes (bags/, out/, il.yaml)
lands there; the copy's `.venv` is a link to the virtualenv running these tests (the one
`make venv` made), whose bin/ is first on PATH; AMENT_PREFIX_PATH is that virtualenv,
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, and ROS_DOMAIN_ID block 13's domain
(graph_helpers.module_domain), a `ROS_DOMAIN_ID=42` of the block's own replaced by it. A
`make demo` or `make venv` command is replaced by `test -x .venv/bin/ktc`: the virtualenv is
there already, and the demo's five graph runs are minutes (KTC_DEMO_PROGRESS=1 runs
test/apps/test_progress.py's `ktc demo` of one); any other make target in a run block is
refused. What a block leaves
running (its `&` jobs) is stopped with its process group: SIGINT, then SIGTERM, then SIGKILL.

A block passes when it exits 0 with no "Traceback" in its output and, where its page says
what it prints (CLAIMS), that is there. A ```console block runs each `$ ` command on its own;
what the command prints must be the lines the page shows under it.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml
from graph_helpers import ktc_env, module_domain
from repo_paths import REPO

PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
SHELLS = {"bash", "sh", "console"}
KINDS = {"run", "long", "skip"}
DOMAIN = module_domain(13)  # `ktc` as a user runs it (as test_cli_errors.py)
BLOCK_TIMEOUT = 900.0  # s: one block, on a loaded machine
STAND_IN = "test -x .venv/bin/ktc"  # for `make demo` / `make venv`: the virtualenv is there

OPEN = re.compile(r"^( *)(`{3,})(.*)$")
MARKER = re.compile(r"^\s*<!-- docs-test: (\w+)(.*?) -->\s*$")
OTHER_MAKE = re.compile(r"(?:^|[\s;&(])make (?!demo\b|venv\b)[a-z]")


@dataclass
class Block:
    """A fenced block of a page: its language, its text (without the fence's indent), the
    line of its opening fence, and its marker's kind and words."""

    page: Path
    line: int
    lang: str
    text: str
    kind: str | None = None
    args: str = ""
    env: dict[str, str] = field(default_factory=dict)  # NAME=VALUE, upper case
    subs: dict[str, str] = field(default_factory=dict)  # name=value, lower case

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(REPO)}:{self.line}"

    @property
    def key(self) -> str:
        """Its name in CLAIMS: its page and its first command."""
        first = next(x for x in self.text.splitlines() if x.strip() and not x.startswith("#"))
        return f"{self.page.name}: {first.split('#')[0].strip()}"


def page_blocks(page: Path) -> Iterator[Block]:
    lines = page.read_text().splitlines()
    i = 0
    while i < len(lines):
        opened = OPEN.match(lines[i])
        if not opened:
            i += 1
            continue
        indent, fence, lang = len(opened.group(1)), opened.group(2), opened.group(3).strip()
        end = i + 1
        while end < len(lines) and lines[end].strip() != fence:
            end += 1
        body = "\n".join(x[indent:] if not x[:indent].strip() else x.lstrip()
                         for x in lines[i + 1:end])
        block = Block(page, i + 1, lang, body + "\n")
        marker = MARKER.match(lines[i - 1]) if i > 0 else None
        if marker:
            block.kind, block.args = marker.group(1), marker.group(2).strip()
            if block.kind in ("run", "long"):
                for word in shlex.split(block.args):
                    name, eq, value = word.partition("=")
                    assert eq, f"{block.where}: {word!r}: a run marker's words are NAME=VALUE"
                    (block.env if name.isupper() else block.subs)[name] = value
        yield block
        i = end + 1


BLOCKS = [b for p in PAGES for b in page_blocks(p)]


def marked(kind: str) -> list[Block]:
    return [b for b in BLOCKS if b.lang in SHELLS and b.kind == kind]


# -- the convention ---------------------------------------------------------------------------
def test_every_shell_block_says_whether_it_is_run():
    bare = [b.where for b in BLOCKS if not b.lang]
    assert not bare, ("fenced blocks without a language (```bash, ```text, ...: a shell "
                      f"block must say it is one): {bare}")
    unmarked = [b.where for b in BLOCKS if b.lang in SHELLS and b.kind not in KINDS]
    assert not unmarked, ("shell blocks without a `<!-- docs-test: run | long | skip REASON "
                          "-->` line right before their fence (test/package/test_docs_run.py"
                          f" says which): {unmarked}")
    reasonless = [b.where for b in marked("skip") if len(b.args.split()) < 2]
    assert not reasonless, f"skipped blocks must say why: {reasonless}"
    assert marked("run"), "the parse found no block to run"


def test_every_marker_is_right_before_a_shell_block():
    stray = []
    for page in PAGES:
        fences = {b.line - 1 for b in page_blocks(page) if b.lang in SHELLS}
        for n, line in enumerate(page.read_text().splitlines(), 1):
            if MARKER.match(line) and n not in fences:
                stray.append(f"{page.relative_to(REPO)}:{n}")
    assert not stray, f"docs-test markers not right before a shell block's fence: {stray}"


def test_every_claim_names_one_run_block():
    keys = [b.key for b in [*marked("run"), *marked("long")]]
    assert len(set(keys)) == len(keys), f"two run blocks begin alike: {sorted(keys)}"
    assert set(CLAIMS) <= set(keys), sorted(set(CLAIMS) - set(keys))


def test_the_substitutions():
    block = Block(REPO / "README.md", 1, "bash", "make demo   # all\nexport ROS_DOMAIN_ID=42\n"
                  "ktc bringup --duration 20 &\nsleep 5; ktc analyse --duration=3\n",
                  subs={"duration": "5", "sleep": "1"})
    assert substitute(block).splitlines() == [
        f"{STAND_IN} # all", f"export ROS_DOMAIN_ID={DOMAIN}", "ktc bringup --duration 5 &",
        "sleep 1; ktc analyse --duration=5"]
    with pytest.raises(AssertionError, match="replaces nothing"):
        substitute(Block(block.page, 1, "bash", "ktc study\n", subs={"rate": "2"}))
    with pytest.raises(AssertionError, match="make target"):
        substitute(Block(block.page, 1, "bash", "make report\n"))
    assert console_steps("$ a # x\nout 1\n\n$ b\n") == [("a # x", ["out 1"]), ("b", [])]


# -- what a block becomes -----------------------------------------------------------------------
def substitute(block: Block) -> str:
    """The block's text as this test runs it (the module docstring says what changes)."""
    text = re.sub(r"\bROS_DOMAIN_ID=\d+", f"ROS_DOMAIN_ID={DOMAIN}", block.text)
    text = re.sub(r"(?m)^(\s*)make (?:demo|venv)\b[^#\n]*", rf"\g<1>{STAND_IN} ", text)
    assert not OTHER_MAKE.search(text), \
        f"{block.where}: runs a make target this test cannot stand in for: mark it long or skip"
    for name, value in block.subs.items():
        if name == "graph":
            continue
        pattern = rf"(?<![\w-])(--{re.escape(name)}[ =]|{re.escape(name)} +)(?!-)[^\s;&|)]+"
        text, n = re.subn(pattern, lambda m, v=value: m.group(1) + v, text)
        assert n, f"{block.where}: the marker's {name}={value} replaces nothing"
    return text


def console_steps(text: str) -> list[tuple[str, list[str]]]:
    """A console block's (command, the lines the page shows it printing)."""
    steps: list[tuple[str, list[str]]] = []
    for line in text.rstrip("\n").splitlines():
        if line.startswith("$ "):
            steps.append((line[2:], []))
        elif steps:
            steps[-1][1].append(line.rstrip())
        else:
            raise AssertionError(f"console output before any `$ ` command: {line!r}")
    return [(c, out[:-1] if out and not out[-1] else out) for c, out in steps]


# -- running ----------------------------------------------------------------------------------
def repo_copy(dest: Path) -> Path:
    """The tracked files as the working tree has them, and what `make venv` made beside
    them: `.venv` a link to this one, and the compiled tick's cache (`ktc warmup`; numba
    keys it by the source's stamp, which copy2 keeps), without which every node of a block
    would compile its kernels on start."""
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True,
                            check=True).stdout.decode().split("\0")
    cache = [str(p.relative_to(REPO)) for pattern in ("*.nbi", "*.nbc")
             for p in (REPO / "kinova_torque_ctrl").rglob(f"__pycache__/{pattern}")]
    for name in [*filter(None, listed), *cache]:
        if (REPO / name).is_file():  # not a deleted one
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, dest / name)
    (dest / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)
    return dest


def base_env(tmp: Path) -> dict[str, str]:
    env = ktc_env(tmp, DOMAIN)
    env["PATH"] = os.pathsep.join([str(Path(sys.prefix) / "bin"), env.get("PATH", "")])
    env["AMENT_PREFIX_PATH"] = sys.prefix
    env.pop("VIRTUAL_ENV", None)
    return env


def group_alive(pgid: int) -> bool:
    """Whether a process of group `pgid` still runs (a zombie does not)."""
    for d in Path("/proc").iterdir():
        try:
            fields = (d / "stat").read_text().rpartition(")")[2].split()
        except OSError:  # not a process, or gone
            continue
        if len(fields) > 2 and fields[2] == str(pgid) and fields[0] != "Z":
            return True
    return False


def stop_group(pgid: int, grace: float = 20.0) -> None:
    """SIGINT a process group, then SIGTERM, then SIGKILL, until none of it runs."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if not group_alive(pgid):
            return
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            return
        end = time.monotonic() + grace
        while group_alive(pgid) and time.monotonic() < end:
            time.sleep(0.1)


def bash(script: str, cwd: Path, env: dict[str, str], out: Path) -> tuple[int, str]:
    """`script` through bash -e in `cwd`, in a session of its own that is stopped whole once
    bash has ended: (exit code, stdout and stderr)."""
    with open(out, "wb") as f:
        proc = subprocess.Popen(["bash", "-e", "-c", script], cwd=cwd, env=env, stdout=f,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        try:
            code = proc.wait(BLOCK_TIMEOUT)
        except subprocess.TimeoutExpired:
            code = -1
        finally:
            stop_group(proc.pid)
            proc.wait()
    return code, out.read_text(errors="replace")


class Background:
    """`ktc bringup --only NODE...`, the running graph a page's commands talk to: ready once
    each node has logged its executor (its last line at start)."""

    READY = "executor:"

    def __init__(self, nodes: str, cwd: Path, env: dict[str, str]) -> None:
        self.nodes = nodes.split(",")
        self.log = cwd / "graph.log"
        with open(self.log, "wb") as f:
            self.proc = subprocess.Popen(["ktc", "bringup", "--only", *self.nodes], cwd=cwd,
                                         env=env, stdout=f, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True)

    def wait_ready(self, timeout: float = 180.0) -> None:
        end = time.monotonic() + timeout
        while (text := self.log.read_text(errors="replace")).count(self.READY) \
                < len(self.nodes):
            assert self.proc.poll() is None, f"the page's graph ended:\n{text}"
            assert time.monotonic() < end, f"the page's graph did not come up:\n{text}"
            time.sleep(0.1)

    def stop(self) -> str:
        stop_group(self.proc.pid)
        self.proc.wait()
        return self.log.read_text(errors="replace")


@pytest.fixture(scope="module")
def page_graphs(tmp_path_factory) -> Iterator[Callable[[Block], None]]:
    """The graph a block's `graph=` names, started with the page's first such block and
    stopped after the module: the page's commands talk to one running node, as a user's."""
    running: dict[tuple[Path, str], Background] = {}

    def ensure(block: Block) -> None:
        nodes = block.subs.get("graph")
        if nodes and (block.page, nodes) not in running:
            tmp = tmp_path_factory.mktemp("graph")
            running[block.page, nodes] = Background(nodes, tmp, base_env(tmp))
        if nodes:
            running[block.page, nodes].wait_ready()

    yield ensure
    said = [g.stop() for g in running.values()]
    assert not [s for s in said if "Traceback" in s], said


def run_block(block: Block, tmp: Path) -> str:
    """Run one block as the module docstring says; its output (the checks made)."""
    work = repo_copy(tmp / "repo")
    env = {**base_env(tmp), **block.env}
    text = substitute(block)
    if block.lang == "console":
        outputs = []
        for n, (command, expected) in enumerate(console_steps(text)):
            _, got = bash(command, work, env, tmp / f"step{n}.out")
            assert "Traceback" not in got, f"{block.where}: $ {command}\n{got}"
            shown = [x.rstrip() for x in got.strip("\n").splitlines()]
            assert shown == expected, (f"{block.where}: `{command}` prints\n{got}\nnot what "
                                       "the page shows:\n" + "\n".join(expected))
            outputs.append(got)
        return "\n".join(outputs)
    t0, cpu0 = time.monotonic(), os.times()
    code, out = bash(text, work, env, tmp / "block.out")
    cpu = [b - a for a, b in zip(cpu0, os.times(), strict=True)]
    print(f"{block.where}: {time.monotonic() - t0:.1f} s, {cpu[2] + cpu[3]:.1f} s CPU")
    assert code == 0, f"{block.where} exited {code}:\n{text}\n---\n{out[-6000:]}"
    assert "Traceback" not in out, f"{block.where}:\n{out[-6000:]}"
    if block.key in CLAIMS:
        CLAIMS[block.key](out, work)
    return out


@pytest.mark.graph
@pytest.mark.parametrize("block", marked("run"), ids=lambda b: b.where)
def test_the_docs_blocks_run(block, tmp_path, page_graphs):
    page_graphs(block)
    run_block(block, tmp_path)


@pytest.mark.graph
@pytest.mark.long
@pytest.mark.parametrize("block", marked("long"), ids=lambda b: b.where)
def test_the_docs_long_blocks_run(block, tmp_path, page_graphs):
    page_graphs(block)
    run_block(block, tmp_path)


# -- what the pages say a block prints --------------------------------------------------------
def _switched(out: str, _work: Path) -> None:
    """README: `ktc switch ET` while it moves; the analysis is ET's (the switch comes before
    the tracking phase; on a very fast machine within it: PF->ET)."""
    assert "Set parameter successful" in out, out
    assert re.search(r": (PF->)?ET, 1\.25 kg: RMSE", out), out


def results_rows() -> list[str]:
    """The rows of results.md's Tables I and II (our RMSE and the paper's)."""
    table = next(b.text for b in BLOCKS if b.page.name == "results.md"
                 and b.text.startswith("Table I: free motion"))
    return [x.rstrip() for x in table.splitlines() if re.match(r"^  \S.*\d$", x)]


def _study_is_results_md(out: str, _work: Path) -> None:
    """simulation.md: `ktc study`, the paper's matrix headless, prints results.md's rows."""
    rows = results_rows()
    assert len(rows) == 5, rows
    shown = {x.rstrip() for x in out.splitlines()}
    assert not [r for r in rows if r not in shown], out


def _dump_is_a_params_file(out: str, work: Path) -> None:
    """tuning.md: the dump is in the params-file layout, holds the value just set, and
    loads back."""
    params = yaml.safe_load((work / "il.yaml").read_text())["/inner_loop"]["ros__parameters"]
    assert params["et"]["lambda"] == 20.0 and "k_mass" in params["pf"], params
    assert "Loaded il.yaml into /inner_loop" in out, out


def _bag_says_its_run(out: str, _work: Path) -> None:
    """analysis.md: `ktc bag info` names the run the bag records; the replay publishes it."""
    assert re.search(r"^Compensator: +ET$", out, re.M), out
    assert re.search(r"^Payload: +1\.25 kg$", out, re.M), out
    assert re.search(r"ktc replay: \d+ messages published", out), out


def _switched_by_hand(out: str, _work: Path) -> None:
    """simulation.md: after `ktc switch ET`, `ktc param get` answers ET."""
    assert re.search(r"Set parameter successful\n(.*\n)*?ET\n", out), out


CLAIMS: dict[str, Callable[[str, Path], None]] = {
    "README.md: make demo": _switched,
    "simulation.md: ktc experiment --compensator ET --payload 1.25 --periods 2 --json":
        _study_is_results_md,
    "tuning.md: ktc param list inner_loop": _dump_is_a_params_file,
    "analysis.md: ktc bringup --compensator ET --payload 1.25 --lockstep --duration 12 "
    "--record": _bag_says_its_run,
    "simulation.md: source .venv/bin/activate": _switched_by_hand,
}
