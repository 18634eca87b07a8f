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


def loads_yaml(text: str) -> Any:
    return yaml.load(text, Loader=RclLoader)
