"""Launch files and `ktc bringup` from one description (`bringup.plan_graph`), checked through
rcl's own parameter parser.

`launch` is not installable here, so the launch files are checked in two halves: their
source (parsed, not run) declares exactly the arguments `bringup.LAUNCH_ARGUMENTS` lists and
takes its nodes, files and overrides from `plan_graph`; and the params files `plan_graph`
gives each node, in the order the launch passes them, are fed to a node through rcl's own
`--ros-args --params-file` parsing (rclpy's `Node` with the parameters its overrides hold),
whose effective values must be the launch arguments'. The way it used to be done (a dict,
which launch_ros writes under `/**`) is shown to lose against the config's node sections.
"""

from __future__ import annotations

import ast
import types
from pathlib import Path

import pytest
import rclpy
import yaml
from graph_helpers import module_domain

from kinova_torque_ctrl.apps.bringup import (
    KORTEX_NODES,
    LAUNCH_ARGUMENTS,
    NODES,
    GraphOptions,
    plan_graph,
)
from kinova_torque_ctrl.core.config import ConfigError, default_config_path

LAUNCH = Path(__file__).resolve().parent.parent / "launch"
DOMAIN = module_domain(17)


def effective(name: str, files: list[Path], ros_args: list[str] | None = None) -> dict:
    """The parameters node `name` starts with from these params files, as rcl parses them
    (the overrides rclpy's Node takes from `--ros-args --params-file ...`), with `ros_args`
    before them (`-r __ns:=/arm1`: the node in a namespace)."""
    ctx = rclpy.Context()
    args = ["--ros-args", *(ros_args or []),
            *(a for f in files for a in ("--params-file", str(f)))]
    rclpy.init(args=args, context=ctx, domain_id=DOMAIN)
    try:
        node = rclpy.create_node(name, context=ctx, start_parameter_services=False,
                                 automatically_declare_parameters_from_overrides=True)
        try:
            return {p: node.get_parameter(p).value for p in node._parameters}
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def launch_files(plan, tmp_path: Path, name: str) -> list[Path]:
    """The files a launch file passes node `name`: plan.files, then the overrides."""
    over = tmp_path / "overrides.yaml"
    over.write_text(plan.overrides_yaml())
    return [*plan.files[name], over]


@pytest.mark.parametrize("compensator, payload, stepping", [
    ("ET", 1.25, "realtime"), ("ID", 0.5, "lockstep")])
def test_sim_launch_arguments_take_effect_in_each_node(tmp_path, compensator, payload,
                                                      stepping):
    plan = plan_graph(GraphOptions(compensator=compensator, payload=payload, duration=3.0,
                                   stepping=stepping, record=True))
    assert plan.nodes == NODES
    inner = effective("inner_loop", launch_files(plan, tmp_path, "inner_loop"))
    assert inner["compensator"] == compensator and inner["stepping"] == stepping
    assert inner["use_sim_time"] is True
    bridge = effective("sim_bridge", launch_files(plan, tmp_path, "sim_bridge"))
    assert bridge["plant.payload.mass"] == payload and bridge["duration"] == 3.0
    assert bridge["stepping"] == stepping
    recorder = effective("recorder", launch_files(plan, tmp_path, "recorder"))
    assert recorder["name"] == f"graph_{compensator}"


def test_the_config_argument_replaces_the_packages_file_in_every_node(tmp_path):
    """`config:=FILE` (sim.launch.py's `_config`, compiled from its source): that file's
    gains reach the nodes, the package's do not, and the choices still win over it."""
    doc = yaml.safe_load(default_config_path().read_text())
    doc["inner_loop"]["ros__parameters"]["pf"]["k_mass"] = 33.0
    doc["inner_loop"]["ros__parameters"]["compensator"] = "ID"
    custom = tmp_path / "my_gains.yaml"
    custom.write_text(yaml.safe_dump(doc))
    context = types.SimpleNamespace(launch_configurations={"config": f" {custom} "})
    config = _launch_function("_config")(context)
    assert config == custom
    assert _launch_function("_config")(
        types.SimpleNamespace(launch_configurations={"config": ""})) is None
    plan = plan_graph(GraphOptions(compensator="ET", config=config))
    inner = effective("inner_loop", launch_files(plan, tmp_path, "inner_loop"))
    assert inner["pf.k_mass"] == 33.0 and inner["compensator"] == "ET"
    assert all(custom in files and default_config_path() not in files
               for files in plan.files.values())


def test_a_dict_under_the_wildcard_loses_against_the_configs_node_section(tmp_path):
    """Why the overrides are per node: launch_ros writes `parameters=[{...}]` under `/**`,
    and the config's `inner_loop:` section wins over it, last file or not."""
    config = yaml.safe_load(default_config_path().read_text())
    assert config["inner_loop"]["ros__parameters"]["compensator"] == "PF"
    wildcard = tmp_path / "wildcard.yaml"
    wildcard.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"compensator": "ET"}}}))
    assert effective("inner_loop", [default_config_path(), wildcard])["compensator"] == "PF"


def test_kortex_launch_gives_the_arms_file_to_the_bridge_and_the_control_nodes(tmp_path):
    plan = plan_graph(GraphOptions(compensator="ET", payload=1.25, stepping="realtime",
                                   kortex=True, record=True, bag_name="gen3_ET",
                                   params={"kortex_bridge": {"ip": "10.0.0.7"}}))
    assert plan.nodes == KORTEX_NODES
    assert [f.name for f in plan.files["recorder"]] == ["gen3_sim.yaml"]
    for n in ("kortex_bridge", "task_qp", "inner_loop"):
        assert [f.name for f in plan.files[n]] == ["gen3_sim.yaml", "gen3_kortex.yaml"]
    bridge = effective("kortex_bridge", launch_files(plan, tmp_path, "kortex_bridge"))
    assert bridge["ip"] == "10.0.0.7" and bridge["stepping"] == "realtime"
    assert bridge["use_sim_time"] is False and bridge["emulated"] is False
    inner = effective("inner_loop", launch_files(plan, tmp_path, "inner_loop"))
    assert inner["compensator"] == "ET" and inner["use_sim_time"] is False
    emulated = plan_graph(GraphOptions(payload=1.25, stepping="realtime", kortex=True,
                                       emulated=True))
    assert all(len(f) == 1 for f in emulated.files.values())  # no arm: no arm's file
    assert emulated.overrides["kortex_bridge"]["plant"]["payload"]["mass"] == 1.25


@pytest.mark.parametrize("options, problem", [
    (GraphOptions(compensator="XY"), "compensator"),
    (GraphOptions(payload=-1.0), "payload"),
    (GraphOptions(kortex=True), "--realtime"),
    (GraphOptions(record=True, bag_name="../up"), "name"),
])
def test_a_launch_choice_the_nodes_would_refuse_is_refused_before_any_node(options, problem):
    with pytest.raises((ConfigError, ValueError), match=problem):
        plan_graph(options)


@pytest.mark.parametrize("launch_file", sorted(LAUNCH_ARGUMENTS))
def test_each_launch_file_declares_its_arguments_and_takes_the_plan(launch_file):
    tree = ast.parse((LAUNCH / launch_file).read_text())
    declared = [c.args[0].value for c in ast.walk(tree) if isinstance(c, ast.Call)
                and getattr(c.func, "id", None) == "DeclareLaunchArgument"]
    assert sorted(declared) == sorted(LAUNCH_ARGUMENTS[launch_file])
    calls = {getattr(c.func, "id", None) for c in ast.walk(tree) if isinstance(c, ast.Call)}
    assert {"plan_graph", "GraphOptions", "Node"} <= calls
    # Every node it starts is one of the plan's (its name and executable from plan.nodes).
    nodes = [c for c in ast.walk(tree) if isinstance(c, ast.Call)
             and getattr(c.func, "id", None) == "Node"]
    assert len(nodes) == 1
    kw = {k.arg: k.value for k in nodes[0].keywords}
    assert isinstance(kw["name"], ast.Name) and isinstance(kw["executable"], ast.Name)
    assert "plan.nodes" in ast.unparse(tree) and "plan.files" in ast.unparse(kw["parameters"])
    # In the plan's namespace, with its remaps and its namespaced copies of the files.
    assert ast.unparse(kw["namespace"]) == "plan.namespace or None"
    assert ast.unparse(kw["remappings"]) == "list(plan.remaps)"
    assert "plan.params_files" in ast.unparse(tree)


# -- namespaces -------------------------------------------------------------------------------
def test_a_namespaced_plan_gives_each_node_the_configs_section_and_the_arguments(tmp_path):
    """rcl gives a bare `inner_loop:` section to /inner_loop only: in /arm1, the config's
    own sections (the gains) would not reach /arm1/inner_loop. The plan's copies qualify
    them, and the overrides too, so that every value arrives as at the root."""
    root = plan_graph(GraphOptions(compensator="ET", payload=1.25, record=True))
    plan = plan_graph(GraphOptions(compensator="ET", payload=1.25, record=True,
                                   namespace="arm1/"))
    assert (root.namespace, plan.namespace) == ("", "/arm1")
    assert root.ros_args() == [] and root.params_files(tmp_path) == {
        f: f for f in root.params_files(tmp_path)}
    assert plan.ros_args() == ["-r", "__ns:=/arm1", "-r", "/clock:=clock"]
    copies = plan.params_files(tmp_path)
    over = tmp_path / "overrides.yaml"
    over.write_text(plan.overrides_yaml())
    config = yaml.safe_load(default_config_path().read_text())
    k_mass = config["inner_loop"]["ros__parameters"]["pf"]["k_mass"]
    root_over = tmp_path / "root_overrides.yaml"
    root_over.write_text(root.overrides_yaml())
    for name in plan.nodes:
        at_root = effective(name, [*root.files[name], root_over])
        in_ns = effective(name, [*(copies[f] for f in plan.files[name]), over],
                          plan.ros_args())
        assert in_ns == at_root, name  # the very same values, in /arm1
    inner = effective("inner_loop", [copies[default_config_path()], over], plan.ros_args())
    assert inner["compensator"] == "ET" and inner["pf.k_mass"] == k_mass
    assert inner["use_sim_time"] is True
    bridge = effective("sim_bridge", [copies[default_config_path()], over], plan.ros_args())
    assert bridge["plant.payload.mass"] == 1.25
    # The config file itself, in /arm1: only its /** section arrives, not inner_loop's.
    bare = effective("inner_loop", [default_config_path()], plan.ros_args())
    assert "pf.k_mass" not in bare and "compensator" not in bare
    assert "rate_hz" in bare


@pytest.mark.parametrize("bad", ["1arm", "arm-1", "arm1//x", "a b"])
def test_a_namespace_rcl_would_refuse_is_refused_before_any_node(bad):
    with pytest.raises(ConfigError, match="--namespace"):
        plan_graph(GraphOptions(namespace=bad))


def _launch_function(name: str):
    """A function of sim.launch.py, compiled from its source (`launch` is not installable
    here) with the module's imports it may use."""
    tree = ast.parse((LAUNCH / "sim.launch.py").read_text())
    fn = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == name)
    scope: dict = {"Path": Path}
    exec(compile(ast.Module(body=[fn], type_ignores=[]), "sim.launch.py", "exec"), scope)
    return scope[name]


def _launch_namespace():
    """The namespace argument under a pushed one, as launch_ros resolves it."""
    return _launch_function("_namespace")


@pytest.mark.parametrize("arg, pushed, expected", [
    ("", None, ""), ("arm1", None, "/arm1"), ("/arm1", "/lab", "/arm1"),
    ("arm1", "/lab", "/lab/arm1"), ("", "/lab", "/lab")])
def test_the_launch_namespace_goes_under_a_pushed_one(arg, pushed, expected):
    context = types.SimpleNamespace(launch_configurations={
        "namespace": arg, **({"ros_namespace": pushed} if pushed else {})})
    ns = _launch_namespace()(context)
    assert plan_graph(GraphOptions(namespace=ns)).namespace == expected
    assert "def _namespace(context):" in (LAUNCH / "kortex.launch.py").read_text()
