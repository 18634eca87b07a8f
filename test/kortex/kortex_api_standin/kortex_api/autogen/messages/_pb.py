"""What the stand-in's messages share: protobuf's Python behaviour, in plain Python.

As protobuf's generated classes do: every field has its type's default; an unknown field name
is refused (AttributeError); a message or repeated field cannot be assigned (AttributeError:
set its fields, or `.add()` to a repeated one); int fields take integers only (TypeError),
uint32 fields refuse negatives (ValueError); `float` fields (32-bit, as every float of
BaseCyclic's messages is) read back rounded to float32. An enum is an `EnumWrapper` with
`Name`/`Value`, its values also module constants.
"""

from __future__ import annotations

import numbers
import struct
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

INT, UINT, FLOAT, STR, BOOL = "int32", "uint32", "float", "string", "bool"
_DEFAULTS: dict[str, Any] = {INT: 0, UINT: 0, FLOAT: 0.0, STR: "", BOOL: False}
_F32 = struct.Struct("f")


def round32(value: float) -> float:
    """A float as a 32-bit field holds it (beyond float32's range: inf, as numpy)."""
    try:
        return _F32.unpack(_F32.pack(value))[0]
    except OverflowError:
        return float(np.float32(value))


class Repeated:
    """Marks a repeated message field of `cls`."""

    def __init__(self, cls: type[Message]) -> None:
        self.cls = cls


class RepeatedComposite(list):
    """A repeated message field: a sequence; `add()` appends a new element and returns it."""

    def __init__(self, cls: type[Message]) -> None:
        super().__init__()
        self._cls = cls

    def add(self, **fields: Any) -> Any:
        m = self._cls(**fields)
        self.append(m)
        return m

    def append(self, m: Any) -> None:  # protobuf's append copies; enough to check the type
        if not isinstance(m, self._cls):
            raise TypeError(f"expected {self._cls.__name__}, got {type(m).__name__}")
        super().append(m)


class Message:
    """A protobuf message: `FIELDS` maps each name to a scalar kind, a Message subclass or
    Repeated(cls)."""

    FIELDS: ClassVar[dict[str, Any]] = {}
    _plan: ClassVar[tuple[dict[str, Any], list[tuple[str, Any]]] | None] = None

    def __init__(self, **fields: Any) -> None:
        plan = type(self).__dict__.get("_plan") or type(self)._make_plan()
        scalars, composites = plan
        own = self.__dict__
        own.update(scalars)
        for name, make in composites:
            own[name] = make()
        for name, value in fields.items():
            setattr(self, name, value)

    @classmethod
    def _make_plan(cls) -> tuple[dict[str, Any], list[tuple[str, Any]]]:
        """Each field's default, worked out once a class: the scalars' values, and how to
        make each message or repeated field (a new one per message)."""
        scalars: dict[str, Any] = {}
        composites: list[tuple[str, Any]] = []
        for name, kind in cls.FIELDS.items():
            if isinstance(kind, Repeated):
                composites.append((name, lambda c=kind.cls: RepeatedComposite(c)))
            elif isinstance(kind, type):
                composites.append((name, kind))
            else:
                scalars[name] = _DEFAULTS[kind]
        cls._plan = (scalars, composites)
        return cls._plan

    def __setattr__(self, name: str, value: Any) -> None:
        kind = self.FIELDS.get(name)
        if type(value) is float and kind == FLOAT:  # the 1 kHz path: no ABC checks
            object.__setattr__(self, name, round32(value))
            return
        if kind is None:
            raise AttributeError(f"{type(self).__name__} has no field {name!r}")
        if not isinstance(kind, str):
            raise AttributeError(f"Assignment not allowed to field {name!r} in protocol "
                                 f"message object.")
        if kind in (INT, UINT):
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise TypeError(f"{value!r} has type {type(value).__name__}, but expected "
                                f"one of: int ({type(self).__name__}.{name})")
            if kind == UINT and not 0 <= int(value) < 2**32:
                raise ValueError(f"Value out of range: {value} ({type(self).__name__}.{name})")
            value = int(value)
        elif kind == FLOAT:
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise TypeError(f"{value!r} has type {type(value).__name__}, but expected "
                                f"one of: int, float ({type(self).__name__}.{name})")
            value = round32(float(value))
        elif kind == STR and not isinstance(value, str):
            raise TypeError(f"{value!r} is not a str ({type(self).__name__}.{name})")
        object.__setattr__(self, name, value)

    if TYPE_CHECKING:  # fields are dynamic, as protobuf's are to a type checker
        def __getattr__(self, name: str) -> Any: ...

    def __repr__(self) -> str:
        body = ", ".join(f"{n}={getattr(self, n)!r}" for n in self.FIELDS)
        return f"{type(self).__name__}({body})"


class EnumWrapper:
    """protobuf's EnumTypeWrapper: Name(number), Value(name), keys(), values(), items()."""

    def __init__(self, name: str, values: dict[str, int]) -> None:
        self._name = name
        self._values = dict(values)
        self._names = {v: k for k, v in values.items()}

    def Name(self, number: int) -> str:
        try:
            return self._names[number]
        except KeyError:
            raise ValueError(f"Enum {self._name} has no name defined for value {number!r}"
                             ) from None

    def Value(self, name: str) -> int:
        try:
            return self._values[name]
        except KeyError:
            raise ValueError(f"Enum {self._name} has no value defined for name {name!r}"
                             ) from None

    def keys(self) -> list[str]:
        return list(self._values)

    def values(self) -> list[int]:
        return list(self._values.values())

    def items(self) -> list[tuple[str, int]]:
        return list(self._values.items())
