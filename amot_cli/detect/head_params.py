"""Contract 2: the family keys ``amot.<family>.<key>`` of the anchor-free head families.

One typed dataclass per family. Each field's ``metadata`` names its converter (string ->
value) and formatter (value -> string); :func:`parse_params` and :func:`params_to_props` are the
one mechanism for both families. A field without a default is a required key; an
``amot.<family>.*`` key that is not a field is an error (a typo must not be ignored).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Callable, TypeVar


def _bool(text: str) -> bool:
    t = text.strip().lower()
    if t not in ("true", "false"):
        raise ValueError(f"expected true or false, not {text!r}")
    return t == "true"


def _strides(text: str) -> tuple[int, ...]:
    values = json.loads(text)
    if (not isinstance(values, list) or not values
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in values)):
        raise ValueError(f"expected a JSON list of positive integers such as [8,16,32], not {text!r}")
    return tuple(values)


def _choice(*names: str) -> Callable[[str], str]:
    def parse(text: str) -> str:
        t = text.strip().lower()
        if t not in names:
            raise ValueError(f"expected {' or '.join(names)}, not {text!r}")
        return t
    return parse


def _unit_interval(text: str) -> float:
    v = float(text)
    if not 0.0 < v <= 1.0:
        raise ValueError(f"expected a number in (0, 1], not {text!r}")
    return v


def _offset(text: str) -> float:
    v = float(text)
    if not 0.0 <= v < 1.0:
        raise ValueError(f"expected a number in [0, 1), not {text!r}")
    return v


def _positive_int(text: str) -> int:
    v = int(text)
    if v < 1:
        raise ValueError(f"expected an integer >= 1, not {text!r}")
    return v


def _name(text: str) -> str:
    if not text.strip():
        raise ValueError("expected an output name")
    return text.strip()


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return json.dumps(list(value))
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _key(parse: Callable[[str], Any], doc: str, default: Any = dataclasses.MISSING) -> Any:
    return field(default=default, metadata={"parse": parse, "doc": doc})


@dataclass(frozen=True)
class GflParams:
    """``amot.gfl.*``: NanoDet / GFL heads (per-level class scores + distribution regression).

    N = sum over ``strides`` (in order) of ceil(H/s) * ceil(W/s) cells, row-major per level.
    ``layout`` ``split``: outputs ``cls`` [1, N, C] and ``reg`` [1, N, 4 * (reg_max + 1)];
    ``packed``: one output ``output`` [1, N, C + 4 * (reg_max + 1)] (scores, then logits).
    Prior centre of cell (x, y) at stride s: ((x + center_offset) * s, (y + center_offset) * s)
    input px.
    """

    strides: tuple[int, ...] = _key(_strides, "level strides, JSON list, e.g. [8,16,32]")
    reg_max: int = _key(_positive_int, "R: each box side has R+1 distribution bins")
    layout: str = _key(_choice("split", "packed"), "split (cls + reg) or packed (one output)")
    output: str = _key(_name, "the packed output's name", "output")
    score_sigmoid: bool = _key(_bool, "true: scores are already in [0, 1]; false: apply a sigmoid",
                               True)
    center_offset: float = _key(_offset, "prior centre = (cell + offset) * stride", 0.0)
    nms_iou: float = _key(_unit_interval, "class-aware NMS IoU threshold", 0.6)


@dataclass(frozen=True)
class YoloParams:
    """``amot.yolo.*``: ultralytics v8+/YOLO11 and YOLOX exports, one [1, K, N] or [1, N, K]
    output with K = 4 (+1 objectness) + C columns.

    ``output``: its name (None: the model's first output). ``layout``: ``channels_first``
    ([1, K, N]) or ``channels_last`` ([1, N, K]); None: the axis of length K. ``box``: ``cxcywh``
    or ``xyxy``, input px. ``objectness``: column 4 is objectness and score = obj * cls.
    ``grid_strides``: a raw YOLOX head (decode_in_inference=False): per level (in order, cells
    row-major) xy = (raw + cell) * s, wh = exp(raw) * s.
    """

    output: str | None = _key(_name, "the output's name (default: the model's first output)", None)
    layout: str | None = _key(_choice("channels_first", "channels_last"),
                              "channels_first [1,K,N] or channels_last [1,N,K] (default: inferred)",
                              None)
    box: str = _key(_choice("cxcywh", "xyxy"), "box columns, input px", "cxcywh")
    objectness: bool = _key(_bool, "true: column 4 is objectness, score = obj * cls", False)
    grid_strides: tuple[int, ...] | None = _key(
        _strides, "raw-grid level strides, JSON list (YOLOX decode_in_inference=False)", None)
    nms_iou: float = _key(_unit_interval, "class-aware NMS IoU threshold", 0.65)

    def __post_init__(self) -> None:
        if self.grid_strides is not None and self.box != "cxcywh":
            raise ValueError("amot.yolo.grid_strides needs amot.yolo.box = cxcywh")


HeadParams = GflParams | YoloParams
FAMILY_PARAMS: dict[str, type[GflParams] | type[YoloParams]] = {"gfl": GflParams, "yolo": YoloParams}
P = TypeVar("P", GflParams, YoloParams)


def parse_params(cls: type[P], family: str, props: dict[str, str]) -> P:
    """The ``amot.<family>.*`` keys of ``props`` -> ``cls``; ValueError names the bad key."""
    prefix = f"amot.{family}."
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(k for k in props if k.startswith(prefix) and k[len(prefix):] not in fields)
    if unknown:
        raise ValueError(f"unknown key {unknown[0]} (known: {', '.join(prefix + n for n in fields)})")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key = prefix + name
        if key not in props:
            if f.default is dataclasses.MISSING:
                raise ValueError(f"amot.head={family} needs the key {key}")
            continue
        try:
            values[name] = f.metadata["parse"](props[key])
        except (ValueError, TypeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{key}: {exc}") from None
    return cls(**values)


def params_to_props(params: HeadParams, family: str) -> dict[str, str]:
    """``params`` -> its ``amot.<family>.*`` strings (fields left at None are not written)."""
    return {f"amot.{family}.{f.name}": _fmt(getattr(params, f.name))
            for f in dataclasses.fields(params) if getattr(params, f.name) is not None}


def params_doc(cls: type[GflParams] | type[YoloParams], family: str) -> list[tuple[str, str, str]]:
    """(key, default or 'required', meaning) of every key of a family, for docs and ``amot info``."""
    return [(f"amot.{family}.{f.name}",
             "required" if f.default is dataclasses.MISSING else _fmt(f.default), f.metadata["doc"])
            for f in dataclasses.fields(cls)]
