"""Read an ONNX file's opset imports and node types without the ``onnx`` package.

``amot info`` reports the opsets and the quantisation operators of a model; the ``onnx``
package (a 15 MB wheel, not a runtime dependency) is not installed by ``pip install amot``, and
onnxruntime does not expose either fact. An ONNX file is a protobuf ``ModelProto``; the few
fields needed are read from the wire format directly (field numbers from ``onnx.proto``):

* ``ModelProto.opset_import`` (8): ``OperatorSetIdProto`` -- ``domain`` (1), ``version`` (2)
* ``ModelProto.graph`` (7): ``GraphProto.node`` (1): ``NodeProto.op_type`` (4)

Everything else (initializers included: they are skipped by length, never decoded) is
ignored, so a large model costs one read of the file and a walk over its field headers.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Iterator

_VARINT, _I64, _LEN, _I32 = 0, 1, 2, 5


class ProtoError(ValueError):
    """The bytes are not a well-formed protobuf message."""


def _varint(buf: memoryview, pos: int) -> tuple[int, int]:
    """Decode a base-128 varint at ``pos``: (value, next position)."""
    value = shift = 0
    while True:
        if pos >= len(buf):
            raise ProtoError("truncated varint")
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7
        if shift > 63:
            raise ProtoError("varint too long")


def fields(buf: memoryview) -> Iterator[tuple[int, int, int | memoryview]]:
    """(field number, wire type, value) of each field of one message: ints for varints and
    fixed-width fields, a memoryview slice for length-delimited ones."""
    pos, end = 0, len(buf)
    while pos < end:
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == _VARINT:
            value, pos = _varint(buf, pos)
            yield number, wire, value
        elif wire == _LEN:
            size, pos = _varint(buf, pos)
            if pos + size > end:
                raise ProtoError("field runs past the end of the message")
            yield number, wire, buf[pos:pos + size]
            pos += size
        elif wire in (_I64, _I32):
            width = 8 if wire == _I64 else 4
            if pos + width > end:
                raise ProtoError("truncated fixed-width field")
            yield number, wire, int.from_bytes(buf[pos:pos + width], "little")
            pos += width
        else:
            raise ProtoError(f"unsupported wire type {wire}")


@dataclass
class GraphFacts:
    """opset: domain ('ai.onnx' for the default domain) -> version; op_counts: op type -> count."""

    opset: dict[str, int] = field(default_factory=dict)
    op_counts: dict[str, int] = field(default_factory=dict)

    @property
    def nodes(self) -> int:
        return sum(self.op_counts.values())


def read_graph_facts(path: str | os.PathLike[str]) -> GraphFacts:
    """Opset imports and node op types (top-level graph) of the ONNX file at ``path``.

    Raises ``OSError`` if unreadable, :class:`ProtoError` if it is not a protobuf message.
    """
    with open(path, "rb") as fh:
        data = fh.read()
    if not data:
        raise ProtoError("empty file")
    return _facts(memoryview(data))


def _facts(buf: memoryview) -> GraphFacts:
    facts = GraphFacts()
    for number, wire, value in fields(buf):
        if number == 8 and wire == _LEN:                      # opset_import
            domain, version = "", 0
            for n, w, v in fields(value):                     # type: ignore[arg-type]
                if n == 1 and w == _LEN:
                    domain = bytes(v).decode("utf-8", "replace")  # type: ignore[arg-type]
                elif n == 2 and w == _VARINT:
                    version = int(v)                          # type: ignore[arg-type]
            facts.opset[domain or "ai.onnx"] = version
        elif number == 7 and wire == _LEN:                    # graph
            for n, w, v in fields(value):                     # type: ignore[arg-type]
                if n == 1 and w == _LEN:                      # node
                    op = next((bytes(nv).decode("utf-8", "replace") for nn, nw, nv in fields(v)  # type: ignore[arg-type]
                               if nn == 4 and nw == _LEN), "")
                    facts.op_counts[op] = facts.op_counts.get(op, 0) + 1
    return facts
