"""docs/parameters.md is what the config classes generate (`apps/param_reference.py`), and the
node tables there are what each node declares: a parameter added, renamed, re-documented or
given other bounds without `ktc param reference` fails here."""

from __future__ import annotations

import dataclasses

import pytest
from repo_paths import REPO

from kinova_torque_ctrl.apps import param_reference as ref
from kinova_torque_ctrl.cli.ros_commands import PARAM_NODES
from kinova_torque_ctrl.nodes import common
from kinova_torque_ctrl.nodes.kortex_bridge import kortex_bridge_specs

PAGE = REPO / ref.PAGE

#: What each node declares (nodes/common.py, nodes/kortex_bridge.py: `declare_params`).
DECLARED = {"inner_loop": common.inner_loop_specs, "task_qp": common.task_qp_specs,
            "sim_bridge": common.sim_bridge_specs, "recorder": common.recorder_specs,
            "kortex_bridge": kortex_bridge_specs}


def test_the_committed_page_is_what_the_config_classes_generate():
    assert ref.check(PAGE) is None, (
        "docs/parameters.md is stale: run `ktc param reference` (or `make params-doc`) and "
        "commit it")


def test_the_reference_covers_the_nodes_ktc_param_list_knows():
    assert tuple(ref.NODE_SPECS) == PARAM_NODES == tuple(DECLARED)


@pytest.mark.parametrize("node", list(DECLARED))
def test_each_table_lists_what_the_node_declares(node):
    assert ref.NODE_SPECS[node]() == DECLARED[node]()
    assert ref.common_specs() == common.common_specs()


@pytest.mark.parametrize("node", list(DECLARED))
def test_every_declared_parameter_has_a_row_with_its_default_and_bounds(node):
    text = PAGE.read_text()
    for spec in DECLARED[node]():
        row = "| " + " | ".join([f"`{spec.name}`", ref.type_text(spec),
                                 f"`{ref.default_text(spec)}`"])
        assert row in text, f"{node}: no row for {spec.name}"
        assert ref._cell(ref.bounds_text(spec)) in text


def test_a_stale_page_is_caught(tmp_path, monkeypatch):
    """The check has teeth: a changed doc, default or bound is a different page."""
    page = tmp_path / "parameters.md"
    page.write_text(ref.render())
    assert ref.check(page) is None
    specs = ref.common_specs()
    changed = [dataclasses.replace(specs[0], default=500.0), *specs[1:]]
    monkeypatch.setattr(ref, "common_specs", lambda: changed)
    assert "differs" in (ref.check(page) or "")
    assert "missing" in (ref.check(tmp_path / "none.md") or "")


def test_the_command_checks_and_writes(tmp_path, capsys):
    page = tmp_path / "parameters.md"
    assert ref.main(["--output", str(page), "--check"]) == 1
    assert "ktc param reference" in capsys.readouterr().err
    assert ref.main(["--output", str(page)]) == 0
    assert ref.main(["--output", str(page), "--check"]) == 0
    assert page.read_text() == PAGE.read_text()


def test_a_file_it_did_not_write_is_kept_unless_forced(tmp_path, capsys):
    """`-o README.md` by mistake: refused with the reason, the file unchanged; --force
    replaces it; a page it wrote is replaced without asking (that is its job)."""
    other = tmp_path / "README.md"
    other.write_text("# my notes\n")
    assert ref.main(["--output", str(other)]) == 2
    err = capsys.readouterr().err
    assert f"{other}: exists and is not a parameter reference" in err and "--force" in err
    assert other.read_text() == "# my notes\n"
    assert ref.main(["--output", str(tmp_path)]) == 2  # a folder: refused, not a traceback
    assert ref.main(["--output", str(other), "--force"]) == 0
    assert other.read_text() == PAGE.read_text()
    stale = tmp_path / "parameters.md"
    stale.write_text(PAGE.read_text().replace("| yes |", "| no |", 1))
    assert ref.main(["--output", str(stale)]) == 0
    assert stale.read_text() == PAGE.read_text()
