"""CDR serialisation with the exact length.

``rclpy.serialization.serialize_message`` (rmw_fastrtps, Jazzy) returns a buffer as long as
Fast CDR's *estimated* size, which for nested sequences (e.g. ``JointTrajectory.points``)
is several bytes more than what was written; the tail is uninitialised memory. rclpy and
``mcap_ros2`` ignore it, but strict readers do not (``rosbags`` refuses such a message:
"CDR message size mismatch"), and a message received off the wire is never padded that way.
:func:`serialize` therefore measures the real XCDR1 length of the message from its type's
introspection data (``SLOT_TYPES``) and cuts the buffer to it.

Only ``rclpy.serialization`` is imported, lazily.
"""

from __future__ import annotations

from typing import Any

__all__ = ["cdr_size", "padding", "serialize"]

_ENCAPSULATION = 4  # the representation header before the payload

_PRIMITIVE_SIZE = {
    "boolean": 1,
    "octet": 1,
    "char": 1,
    "int8": 1,
    "uint8": 1,
    "int16": 2,
    "uint16": 2,
    "int32": 4,
    "uint32": 4,
    "float": 4,
    "int64": 8,
    "uint64": 8,
    "double": 8,
}


class _UnmeasurableError(Exception):
    """A type this module does not measure (wide strings, long double)."""


# Plan opcodes: how to measure one field.
_PRIM, _STR, _STRUCT, _PRIM_SEQ, _STR_SEQ, _STRUCT_SEQ = range(6)
_SEQUENCE_OF = {_PRIM: _PRIM_SEQ, _STR: _STR_SEQ, _STRUCT: _STRUCT_SEQ}
_PLANS: dict[type, list[tuple[str, int, int, bool]]] = {}


def _plan(cls: type) -> list[tuple[str, int, int, bool]]:
    """(field, opcode, element size, has a length prefix) for every field of ``cls``."""
    plan = _PLANS.get(cls)
    if plan is not None:
        return plan
    from rosidl_parser import definition as d

    def size_of(t: Any) -> int:
        size = _PRIMITIVE_SIZE.get(t.typename)
        if size is None:
            raise _UnmeasurableError(t.typename)
        return size

    def kind(t: Any) -> tuple[int, int]:
        """(scalar opcode, primitive size) of a field's (or a sequence element's) type."""
        if isinstance(t, d.BasicType):
            return _PRIM, size_of(t)
        if isinstance(t, d.AbstractWString):
            raise _UnmeasurableError("wstring")
        if isinstance(t, d.AbstractString):
            return _STR, 0
        return _STRUCT, 0

    plan = []
    fields = cls.get_fields_and_field_types()  # type: ignore[attr-defined]
    slots = cls.SLOT_TYPES  # type: ignore[attr-defined]
    for name, t in zip(fields, slots, strict=True):
        if isinstance(t, d.AbstractNestedType):
            op, size = kind(t.value_type)
            plan.append((name, _SEQUENCE_OF[op], size, isinstance(t, d.AbstractSequence)))
        else:
            op, size = kind(t)
            plan.append((name, op, size, False))
    _PLANS[cls] = plan
    return plan


def _struct(msg: Any, off: int, pads: list[tuple[int, int]] | None = None) -> int:
    """The payload offset after ``msg`` laid out from ``off``; with ``pads``, each
    alignment gap (start, length) is appended to it."""

    def align(n: int) -> int:
        gap = -off % n
        if gap and pads is not None:
            pads.append((off, gap))
        return off + gap

    plan = _plan(type(msg))
    if not plan:  # an empty .msg gets one uint8 member in the generated C type
        return off + 1
    for name, op, size, prefix in plan:
        value = getattr(msg, name)
        if op == _PRIM:
            off = align(size) + size
            continue
        if op == _STR:
            off = align(4) + 5 + len(value.encode("utf-8"))
            continue
        if op == _STRUCT:
            off = _struct(value, off, pads)
            continue
        if prefix:
            off = align(4) + 4
        if op == _PRIM_SEQ:
            n = len(value)
            if n:
                off = align(size) + n * size
        elif op == _STR_SEQ:
            for item in value:
                off = align(4) + 5 + len(item.encode("utf-8"))
        else:
            for item in value:
                off = _struct(item, off, pads)
    return off


def cdr_size(msg: Any) -> int | None:
    """The exact CDR length of ``msg`` (with the 4-byte header), or None if not measurable."""
    try:
        return _ENCAPSULATION + _struct(msg, 0)
    except _UnmeasurableError:
        return None


def padding(msg: Any) -> list[tuple[int, int]]:
    """The alignment gaps of ``msg``'s CDR as (byte offset, length), offsets counted from
    the buffer's start (the 4-byte header included). Fast CDR leaves these bytes as it
    found the buffer (uninitialised: they differ between two serialisations of one
    message), so a byte-for-byte comparison with rclpy's output skips them. ValueError
    for a type this module does not measure."""
    pads: list[tuple[int, int]] = []
    try:
        _struct(msg, 0, pads)
    except _UnmeasurableError as exc:
        raise ValueError(f"cannot lay out {type(msg).__name__}: {exc}") from None
    return [(_ENCAPSULATION + at, n) for at, n in pads]


def serialize(msg: Any) -> bytes:
    """Serialise a ROS message to CDR bytes of the exact length (see the module doc)."""
    from rclpy.serialization import serialize_message

    data = serialize_message(msg)
    size = cdr_size(msg)
    if size is not None and size < len(data):
        return data[:size]
    return data
