"""Params files read the way rcl reads them, so that one file means one thing.

The nodes get their parameters from rcl's YAML parser (rcl_yaml_param_parser, `get_value`
in src/parse.c); the launcher and the headless run read the same files in Python. PyYAML's
rules (YAML 1.1) differ from rcl's: `1.0e9` is a string to PyYAML and a number to rcl, `010`
is 8 to both but `0x10` only to rcl, `~` is None to PyYAML and a string to rcl. So every
unquoted scalar is read here as rcl reads it:

- one of y Y yes Yes YES true True TRUE on On ON -> true; n N no No NO false False FALSE
  off Off OFF -> false;
- a C integer (strtoll, base 0: 42, -7, 0x2A, 052) that fits in 64 bits -> int;
- a C double (strtod: 1.5, 1e9, .5, -3., inf, nan) or .inf/.nan in YAML's spellings -> float;
- anything else -> string.

Quoted scalars, block scalars, explicitly tagged ones (`!!str 5`) and mapping keys are
strings, as in rcl. Sequences and mappings are as usual. No rclpy here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

_TRUE = frozenset("Y y yes Yes YES true True TRUE on On ON".split())
_FALSE = frozenset("N n no No NO false False FALSE off Off OFF".split())
_DEC = re.compile(r"[+-]?[1-9][0-9]*\Z|[+-]?0\Z")
_OCT = re.compile(r"[+-]?0[0-7]+\Z")
_HEX = re.compile(r"[+-]?0[xX][0-9a-fA-F]+\Z")
_FLOAT = re.compile(r"[+-]?(([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|inf(inity)?|nan)\Z",
                    re.IGNORECASE)
_YAML_INF = {".inf", ".Inf", ".INF", "+.inf", "+.Inf", "+.INF"}
_YAML_NINF = {"-.inf", "-.Inf", "-.INF"}
_YAML_NAN = {".nan", ".NaN", ".NAN"}
_PLAIN = "tag:kinova_torque_ctrl,2026:rcl-plain"


def rcl_scalar(text: str) -> bool | int | float | str:
    """An unquoted scalar as rcl's parser types it (module docstring)."""
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    value: int | None = None
    if _DEC.match(text):
        value = int(text, 10)
    elif _OCT.match(text):
        value = int(text, 8)
    elif _HEX.match(text):
        value = int(text, 16)
    if value is not None and -(2**63) <= value < 2**63:
        return value
    if text in _YAML_INF:
        return math.inf
    if text in _YAML_NINF:
        return -math.inf
    if text in _YAML_NAN:
        return math.nan
    if _FLOAT.match(text):
        x = float(text)
        if math.isinf(x) and "inf" not in text.lower():
            return text  # strtod overflows (ERANGE): rcl keeps the string
        return x
    if value is not None and math.isfinite(float(value)):  # beyond 64 bits: strtod's double
        return float(value)
    return text


class RclLoader(yaml.SafeLoader):
    """PyYAML's safe loader with rcl's typing of unquoted scalars."""

    def resolve(self, kind: Any, value: Any, implicit: Any) -> str:
        if kind is yaml.ScalarNode and implicit[0]:
            return _PLAIN  # unquoted, untagged: typed as rcl does
        return super().resolve(kind, value, implicit)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        for key, _ in node.value:  # rcl's keys are names: `y:` or `on:` stay strings
            if isinstance(key, yaml.ScalarNode) and key.tag == _PLAIN:
                key.tag = "tag:yaml.org,2002:str"
        return super().construct_mapping(node, deep)


def _construct_plain(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> Any:
    return rcl_scalar(loader.construct_scalar(node))


RclLoader.add_constructor(_PLAIN, _construct_plain)


def load_yaml(path: Path) -> Any:
    """A params file's document, typed as rcl types it. Raises OSError, yaml.YAMLError."""
    return yaml.load(path.read_text(), Loader=RclLoader)


def yaml_problem(exc: yaml.YAMLError) -> str:
    """A YAML error in one line: where (line and column, 1-based) and what, without PyYAML's
    excerpt of the text (several lines, a caret under the spot)."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    if problem is None:
        return " ".join(str(exc).split())
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    context = getattr(exc, "context", None)
    return f"{where}{problem}" + (f" ({context})" if context else "")


def read_mapping(path: Path, what: str, expected: str,
                 error: Callable[[str], Exception] = ValueError) -> dict[Any, Any]:
    """A YAML file's top-level mapping, typed as rcl types it (`load_yaml`): the one reader of
    the package's params, study and sweep files. A file that is missing, unreadable, not
    text, not YAML or not a mapping raises `error(message)`, the message naming the file,
    what it should be (`what`: "config file", `expected`: "a mapping of node names to
    ros__parameters") and the problem."""
    try:
        doc = load_yaml(path)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: the {what} is not UTF-8 text") from None
    except yaml.YAMLError as exc:
        raise error(f"{path}: the {what} is not valid YAML: {yaml_problem(exc)}") from None
    if not isinstance(doc, dict):
        raise error(f"{path}: expected {expected}")
    return doc


def loads_yaml(text: str) -> Any:
    return yaml.load(text, Loader=RclLoader)


class _RclDumper(yaml.SafeDumper):
    """Writes scalars so that rcl reads them back as they were (`rcl_scalar`): a string
    rcl would take for a number or a bool (`1e9`, `0x10`, `on`) is quoted; a double is
    written as Python's repr (strtod reads it), inf and NaN in YAML's spelling."""


def _str(dumper: yaml.SafeDumper, s: str) -> yaml.ScalarNode:
    style = None if rcl_scalar(s) == s and isinstance(rcl_scalar(s), str) else "'"
    return dumper.represent_scalar("tag:yaml.org,2002:str", s, style=style)


def _float(dumper: yaml.SafeDumper, x: float) -> yaml.ScalarNode:
    if not math.isfinite(x):
        text = ".nan" if math.isnan(x) else (".inf" if x > 0 else "-.inf")
    else:
        text = repr(x)  # the shortest text that reads back as x
        mantissa, e, exponent = text.partition("e")
        if e and "." not in mantissa:  # 1e+300 -> 1.0e+300: plain YAML (no !!float tag)
            text = f"{mantissa}.0e{exponent}"
    return dumper.represent_scalar("tag:yaml.org,2002:float", text)


def _list(dumper: yaml.SafeDumper, xs: list) -> yaml.SequenceNode:
    return dumper.represent_sequence("tag:yaml.org,2002:seq", xs, flow_style=True)


_RclDumper.add_representer(str, _str)
_RclDumper.add_representer(float, _float)
_RclDumper.add_representer(list, _list)


def dumps_yaml(doc: Any) -> str:
    """`doc` as YAML that rcl (and `load_yaml`) reads back value for value: what the package
    writes for nodes (`ktc param dump`, bringup's namespaced copies and overrides)."""
    return yaml.dump(doc, Dumper=_RclDumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True)
