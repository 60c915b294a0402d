"""The SPEC's ONNX model contract: metadata keys stored in ``metadata_props``.

Everything the runtime needs to use a model lives in the model file. This module is the one
place that knows the key names; the exporter writes them with :meth:`ModelMeta.to_props` and
the runtime reads them with :meth:`ModelMeta.from_props`.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from amot_cli.errors import AmotError

CONTRACT_VERSION = 1
REQUIRED_OUTPUTS = ("hm", "wh", "reg", "id")

# model class name -> VisDrone category id (SPEC "Outputs")
VISDRONE_CATEGORY = {
    "ignored": 0, "pedestrian": 1, "people": 2, "bicycle": 3, "car": 4, "van": 5,
    "truck": 6, "tricycle": 7, "awning-tricycle": 8, "bus": 9, "motor": 10, "others": 11,
}
VISDRONE_NAME = {v: k for k, v in VISDRONE_CATEGORY.items()}
VISDRONE_TEN = [VISDRONE_NAME[i] for i in range(1, 11)]
EVAL_CLASSES = ("pedestrian", "car", "van", "truck", "bus")


@dataclass(frozen=True)
class ModelMeta:
    """Metadata of a contract model. Sizes in pixels, ``input_hw`` is (H, W)."""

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

    @property
    def category_ids(self) -> list[int]:
        """VisDrone category id of each ``hm`` channel (unknown names map to 11, 'others')."""
        return [VISDRONE_CATEGORY.get(name, 11) for name in self.classes]

    def to_props(self) -> dict[str, str]:
        """The ``metadata_props`` key/value strings of the contract."""
        props = {
            "amot.contract": str(self.contract),
            "amot.input_size": f"{self.input_hw[0]}x{self.input_hw[1]}",
            "amot.stride": str(self.stride),
            "amot.classes": json.dumps(list(self.classes)),
            "amot.hm_sigmoid": "true" if self.hm_sigmoid else "false",
            "amot.wh_format": self.wh_format,
            "amot.channel_order": self.channel_order,
            "amot.input_scale": repr(float(self.input_scale)),
            "amot.input_mean": json.dumps([float(v) for v in self.input_mean]),
            "amot.input_std": json.dumps([float(v) for v in self.input_std]),
            "amot.pad_value": repr(float(self.pad_value)),
            "amot.reid_dim": str(self.reid_dim),
            "amot.source": self.source,
        }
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
            classes = tuple(json.loads(get("amot.classes")))
            wh_format = get("amot.wh_format")
            if wh_format not in ("wh", "ltrb"):
                raise ValueError(f"amot.wh_format must be 'wh' or 'ltrb', not {wh_format!r}")
            order = get("amot.channel_order").upper()
            if order not in ("RGB", "BGR"):
                raise ValueError(f"amot.channel_order must be RGB or BGR, not {order!r}")
            mean = tuple(float(v) for v in json.loads(get("amot.input_mean")))
            std = tuple(float(v) for v in json.loads(get("amot.input_std")))
            if len(mean) != 3 or len(std) != 3:
                raise ValueError("amot.input_mean and amot.input_std need 3 values")
            return cls(
                input_hw=(h, w),
                classes=classes,
                stride=int(get("amot.stride")),
                hm_sigmoid=get("amot.hm_sigmoid").strip().lower() == "true",
                wh_format=wh_format,
                channel_order=order,
                input_scale=float(get("amot.input_scale")),
                input_mean=mean,  # type: ignore[arg-type]
                input_std=std,  # type: ignore[arg-type]
                pad_value=float(get("amot.pad_value")),
                reid_dim=int(get("amot.reid_dim")),
                source=props.get("amot.source", ""),
                contract=int(get("amot.contract")),
                extra={k: v for k, v in props.items() if not k.startswith("amot.")},
            )
        except AmotError:
            raise
        except (ValueError, TypeError, json.JSONDecodeError) as exc:
            raise AmotError(f"{where}: bad amot metadata: {exc}") from None
