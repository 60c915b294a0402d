"""The SPEC's ONNX model contract: metadata keys stored in ``metadata_props``.

Everything the runtime needs to use a model lives in the model file. This module (with
:mod:`amot_cli.detect.head_params` for the ``amot.<family>.*`` keys) is the one place that
knows the key names; the exporter writes them with :meth:`ModelMeta.to_props` and the runtime
reads them with :meth:`ModelMeta.from_props`.

Contract 1: a CenterNet/FairMOT model (``hm``, ``wh``, ``reg``, ``id``). Contract 2 adds
``amot.head`` (``centernet`` -- also what a file without the key means -- ``gfl`` or ``yolo``),
the family keys, ``amot.id_stride`` and ``amot.class_map``; a file using any of them must say
``amot.contract`` = 2.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from amot_cli.detect.head_params import FAMILY_PARAMS, HeadParams, params_to_props, parse_params
from amot_cli.errors import AmotError

CONTRACT_VERSION = 1          # what a ModelMeta writes unless told otherwise
CONTRACT_VERSIONS = (1, 2)    # what this runtime reads
REQUIRED_OUTPUTS = ("hm", "wh", "reg", "id")   # contract 1 / the centernet family
HEAD_FAMILIES = ("centernet", "gfl", "yolo")
CONTRACT2_KEYS = ("amot.head", "amot.id_stride", "amot.class_map")
DROPPED = -1                  # category id of a class that maps to nothing (contract 2)

# model class name -> VisDrone category id (SPEC "Outputs")
VISDRONE_CATEGORY = {
    "ignored": 0, "pedestrian": 1, "people": 2, "bicycle": 3, "car": 4, "van": 5,
    "truck": 6, "tricycle": 7, "awning-tricycle": 8, "bus": 9, "motor": 10, "others": 11,
}
VISDRONE_NAME = {v: k for k, v in VISDRONE_CATEGORY.items()}
VISDRONE_TEN = [VISDRONE_NAME[i] for i in range(1, 11)]
EVAL_CLASSES = ("pedestrian", "car", "van", "truck", "bus")
# COCO class name -> VisDrone id, for contract-2 files without amot.class_map (COCO has no van)
COCO_TO_VISDRONE = {"person": 1, "bicycle": 3, "car": 4, "motorcycle": 10, "bus": 9, "truck": 6}


@dataclass(frozen=True)
class ModelMeta:
    """Metadata of a contract model. Sizes in pixels, ``input_hw`` is (H, W).

    ``head``: the head family (``centernet``, ``gfl``, ``yolo``); ``head_params``: its
    ``amot.<family>.*`` keys (None for centernet). ``stride``: the centernet output stride; for
    the other families ``amot.stride`` is optional (0 = not given). ``id_stride``: stride of the
    ``id`` map when it differs from ``stride`` (None = ``stride``). ``class_map``: model class
    name -> VisDrone id (None: map by name, see :attr:`category_ids`).
    """

    input_hw: tuple[int, int]
    classes: tuple[str, ...]
    stride: int = 4
    hm_sigmoid: bool = True
    wh_format: str = "wh"  # "wh" (2 ch) or "ltrb" (4 ch), both in feature cells
    channel_order: str = "RGB"
    input_scale: float = 1.0 / 255.0
    input_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    input_std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    pad_value: float = 127.5
    reid_dim: int = 128
    source: str = ""
    contract: int = CONTRACT_VERSION
    extra: dict[str, str] = field(default_factory=dict)
    head: str = "centernet"
    head_params: HeadParams | None = None
    id_stride: int | None = None
    class_map: dict[str, int | None] | None = None

    def __post_init__(self) -> None:
        """ValueError on a combination the contract does not allow."""
        if self.head not in HEAD_FAMILIES:
            raise ValueError(f"amot.head must be one of {', '.join(HEAD_FAMILIES)}, not {self.head!r}")
        want = FAMILY_PARAMS.get(self.head)
        if (want is None) != (self.head_params is None) or (
                want is not None and not isinstance(self.head_params, want)):
            raise ValueError(f"amot.head={self.head} needs {want.__name__ if want else 'no'} head_params")
        if self.contract not in CONTRACT_VERSIONS:
            raise ValueError(f"amot.contract {self.contract} is not one this amot reads "
                             f"({', '.join(map(str, CONTRACT_VERSIONS))})")
        if self.contract < 2 and (self.head != "centernet" or self.id_stride is not None
                                  or self.class_map is not None):
            raise ValueError("amot.head / amot.id_stride / amot.class_map need amot.contract = 2")
        if self.head == "centernet" and self.id_stride not in (None, self.stride):
            raise ValueError("a centernet model's id map must be at amot.stride")
        if self.id_stride is not None and self.id_stride < 1:
            raise ValueError(f"amot.id_stride must be >= 1, not {self.id_stride}")
        if self.class_map is not None:
            if not isinstance(self.class_map, dict):
                raise ValueError("amot.class_map must be a JSON object {model class name: VisDrone id}")
            unknown = [n for n in self.class_map if n not in self.classes]
            bad = [v for v in self.class_map.values()
                   if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 11)]
            if unknown:
                raise ValueError(f"amot.class_map names {unknown[0]!r}, which is not in amot.classes")
            if bad:
                raise ValueError(f"amot.class_map values must be VisDrone ids 1..11 or null, not {bad[0]!r}")

    @property
    def category_ids(self) -> list[int]:
        """VisDrone category id of each model class, in ``classes`` order.

        Contract 1: by name, unknown names -> 11 ('others'). Contract 2: ``class_map`` if the
        file has one, else VisDrone names by name and COCO names by ``COCO_TO_VISDRONE``;
        a class that maps to nothing is ``DROPPED`` (-1) and never reported.
        """
        if self.contract < 2:
            return [VISDRONE_CATEGORY.get(name, 11) for name in self.classes]
        if self.class_map is not None:
            return [DROPPED if self.class_map.get(n) is None else int(self.class_map[n])
                    for n in self.classes]
        return [VISDRONE_CATEGORY.get(n, COCO_TO_VISDRONE.get(n, DROPPED)) for n in self.classes]

    @property
    def appearance_stride(self) -> int | None:
        """Input pixels per cell of the ``id`` map (``id_stride``, else ``stride``; None if
        neither is known)."""
        return self.id_stride if self.id_stride is not None else (self.stride or None)

    def to_props(self) -> dict[str, str]:
        """The ``metadata_props`` key/value strings of the contract."""
        centernet = self.head == "centernet"
        props = {"amot.contract": str(self.contract),
                 "amot.input_size": f"{self.input_hw[0]}x{self.input_hw[1]}"}
        if centernet or self.stride:
            props["amot.stride"] = str(self.stride)
        props["amot.classes"] = json.dumps(list(self.classes))
        if centernet:
            props["amot.hm_sigmoid"] = "true" if self.hm_sigmoid else "false"
            props["amot.wh_format"] = self.wh_format
        props.update({
            "amot.channel_order": self.channel_order,
            "amot.input_scale": repr(float(self.input_scale)),
            "amot.input_mean": json.dumps([float(v) for v in self.input_mean]),
            "amot.input_std": json.dumps([float(v) for v in self.input_std]),
            "amot.pad_value": repr(float(self.pad_value)),
        })
        if centernet or self.reid_dim:
            props["amot.reid_dim"] = str(self.reid_dim)
        props["amot.source"] = self.source
        if self.contract >= 2:
            props["amot.head"] = self.head
            if self.head_params is not None:
                props.update(params_to_props(self.head_params, self.head))
            if self.id_stride is not None:
                props["amot.id_stride"] = str(self.id_stride)
            if self.class_map is not None:
                props["amot.class_map"] = json.dumps(self.class_map)
        props.update(self.extra)
        return props

    @classmethod
    def from_props(cls, props: dict[str, str], where: str = "model") -> "ModelMeta":
        """Parse contract metadata; a missing or malformed key raises a one-line AmotError."""

        def get(key: str) -> str:
            if key not in props:
                raise AmotError(f"{where}: not an amot model (metadata key '{key}' missing)")
            return props[key]

        try:
            h, w = (int(v) for v in get("amot.input_size").lower().split("x"))
            if h <= 0 or w <= 0:
                raise ValueError(f"amot.input_size must be positive, not {h}x{w}")
            names = json.loads(get("amot.classes"))
            if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
                raise ValueError("amot.classes must be a JSON list of class names")
            classes = tuple(names)
            head = props.get("amot.head", "centernet").strip().lower()
            centernet = head == "centernet"
            wh_format = get("amot.wh_format") if centernet else props.get("amot.wh_format", "wh")
            if wh_format not in ("wh", "ltrb"):
                raise ValueError(f"amot.wh_format must be 'wh' or 'ltrb', not {wh_format!r}")
            order = get("amot.channel_order").upper()
            if order not in ("RGB", "BGR"):
                raise ValueError(f"amot.channel_order must be RGB or BGR, not {order!r}")
            mean = tuple(float(v) for v in json.loads(get("amot.input_mean")))
            std = tuple(float(v) for v in json.loads(get("amot.input_std")))
            if len(mean) != 3 or len(std) != 3:
                raise ValueError("amot.input_mean and amot.input_std need 3 values")
            if not all(v > 0 for v in std):
                raise ValueError(f"amot.input_std values must be positive, not {list(std)}")
            sigmoid = (get("amot.hm_sigmoid") if centernet else props.get("amot.hm_sigmoid", "true")).strip().lower()
            if sigmoid not in ("true", "false"):
                raise ValueError(f"amot.hm_sigmoid must be true or false, not {sigmoid!r}")
            stride = int(get("amot.stride") if centernet else props.get("amot.stride", "0"))
            if stride < (1 if centernet else 0):
                raise ValueError(f"amot.stride must be a positive integer, not {stride}")
            reid_dim = int(get("amot.reid_dim") if centernet else props.get("amot.reid_dim", "0"))
            scale = float(get("amot.input_scale"))
            if reid_dim < 0 or scale <= 0:
                raise ValueError("amot.reid_dim must be >= 0 and amot.input_scale > 0")
            contract = int(get("amot.contract"))
            v2 = [k for k in props if k in CONTRACT2_KEYS
                  or any(k.startswith(f"amot.{f}.") for f in FAMILY_PARAMS)]
            if v2 and contract < 2:
                raise ValueError(f"{v2[0]} is a contract-2 key: the file needs amot.contract = 2")
            family = FAMILY_PARAMS.get(head)
            return cls(
                input_hw=(h, w),
                classes=classes,
                stride=stride,
                hm_sigmoid=sigmoid == "true",
                wh_format=wh_format,
                channel_order=order,
                input_scale=scale,
                input_mean=mean,  # type: ignore[arg-type]
                input_std=std,  # type: ignore[arg-type]
                pad_value=float(get("amot.pad_value")),
                reid_dim=reid_dim,
                source=props.get("amot.source", ""),
                contract=contract,
                extra={k: v for k, v in props.items() if not k.startswith("amot.")},
                head=head,
                head_params=parse_params(family, head, props) if family is not None else None,
                id_stride=int(props["amot.id_stride"]) if "amot.id_stride" in props else None,
                class_map=json.loads(props["amot.class_map"]) if "amot.class_map" in props else None,
            )
        except AmotError:
            raise
        except (ValueError, TypeError, json.JSONDecodeError) as exc:
            raise AmotError(f"{where}: bad amot metadata: {exc}") from None
