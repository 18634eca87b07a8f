"""The layers stay apart (read from the source, every module's imports):

- control, model, sim, hardware, bag and the base modules never import rclpy (bag may use
  `rclpy.serialization`); only the nodes and the ROS clients do;
- a module imports only its own layer or lower ones: base (paths, params_yaml,
  process_status, gen3, errors) < config < model, realtime, dds < control, messages, wire < sim <
  hardware < bag < the headless applications (experiment, study, analysis) < nodes < the
  entry points (bringup, demo, cli, ros_cli, param_client).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "kinova_torque_ctrl"
RANK = {
    "paths": 0, "params_yaml": 0, "process_status": 0, "gen3": 0, "errors": 0,
    "config": 1,
    "model": 2, "realtime": 2, "dds": 2,
    "control": 3, "messages": 3, "wire": 3,
    "sim": 4,
    "hardware": 5,
    "bag": 6,
    "experiment": 7, "study": 7, "analysis": 7,
    "nodes": 8,
    "bringup": 9, "demo": 9, "cli": 9, "ros_cli": 9, "param_client": 9,
}
MAY_USE_RCLPY = {"nodes", "param_client", "ros_cli"}


def modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py"
                  or p.parent != PACKAGE)


def layer_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE).parts
    return rel[0][:-3] if len(rel) == 1 else rel[0]


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute dotted name) of every import in the module."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = [PACKAGE.name, *path.relative_to(PACKAGE).parent.parts]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[:len(pkg) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
                names = [f"{mod}.{a.name}" for a in node.names] if not node.module else [mod]
            else:
                names = [node.module or ""]
            out += [(node.lineno, n) for n in names]
    return out


def test_every_module_has_a_layer():
    missing = sorted({layer_of(p) for p in modules()} - set(RANK))
    assert missing == [], f"give these a rank in RANK: {missing}"


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_run_down_the_layers_and_rclpy_stays_in_the_ros_layer(path):
    me = layer_of(path)
    wrong = []
    for line, name in imports(path):
        parts = name.split(".")
        if parts[0] == "rclpy":
            if me not in MAY_USE_RCLPY and not (me == "bag" and name.startswith(
                    "rclpy.serialization")):
                wrong.append(f"line {line}: {name} (no rclpy in the {me} layer)")
            continue
        if parts[0] != PACKAGE.name or len(parts) < 2:
            continue
        other = parts[1]
        if other in RANK and RANK[other] > RANK[me]:
            wrong.append(f"line {line}: {name} ({me} may not import the higher {other})")
    assert wrong == []


def test_every_error_of_the_package_is_a_ktc_error():
    """One root exception type (pink's manner): every exception class the package defines
    derives from errors.KtcError, so `except KtcError` catches any refusal of ours."""
    import importlib
    import inspect
    import pkgutil

    import kinova_torque_ctrl
    from kinova_torque_ctrl.errors import KtcError

    loose = []
    for mod in pkgutil.walk_packages(kinova_torque_ctrl.__path__, "kinova_torque_ctrl."):
        if ".nodes" in mod.name or mod.name.endswith("__main__"):
            continue  # the nodes need rclpy's message packages; their errors are checked below
        module = importlib.import_module(mod.name)
        for name, obj in vars(module).items():
            if inspect.isclass(obj) and issubclass(obj, Exception) \
                    and obj.__module__ == module.__name__ and not name.startswith("_") \
                    and not issubclass(obj, KtcError):
                loose.append(f"{mod.name}.{name}")
    from kinova_torque_ctrl.nodes.lean_executor import LeanExecutorError

    assert issubclass(LeanExecutorError, KtcError)
    assert not loose, loose
