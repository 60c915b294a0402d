"""What ``amot train`` needs to know about an architecture, behind one interface.

The training loop (:mod:`export.train`), validation and export (:mod:`export.train_eval`) are
one mechanism; an :class:`Arch` supplies the parts that differ: building the network, its
loss, initialising it from ``--init``, which parameters ``--freeze backbone`` freezes, the
training forward, the contract metadata and runner used by validation, and the ONNX export.
:class:`JdeArch` is the small FairMOT-style JDE (``jde-small``, ``jde-medium``);
:class:`export.train_nanodet.NanoDetArch` fine-tunes the bundled COCO NanoDet (``nanodet``).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Callable, Iterable, Protocol

import numpy as np
import torch
from torch import nn

from amot_cli.detect.model_meta import ModelMeta
from amot_cli.errors import AmotError
from export.checkpoint import read_run_checkpoint, state_mismatch
from export.jde_small import ARCHS as JDE_ARCHS
from export.jde_small import build, count_parameters, load_folded_onnx

Runner = Callable[[np.ndarray], dict[str, np.ndarray]]


class Arch(Protocol):
    """One architecture family as the training loop sees it (``cfg``: a TrainConfig)."""

    name: str
    loss_terms: tuple[str, ...]   # the loss parts printed on each progress line
    pad_value: float              # letterbox padding of the training crops (px units)
    batchnorm: bool               # whether the network has BatchNorm layers (for the model card)

    def build(self, cfg) -> nn.Module: ...
    def criterion(self, cfg, model: nn.Module) -> nn.Module: ...
    def initialise(self, cfg, model: nn.Module, echo: Callable[[str], None]) -> bool: ...
    def backbone(self, model: nn.Module) -> Iterable[nn.Parameter]: ...
    def train_outputs(self, model: nn.Module, images: torch.Tensor) -> dict[str, torch.Tensor]: ...
    def meta(self, cfg, model: nn.Module, source: str = "") -> ModelMeta: ...
    def runner(self, model: nn.Module, device: torch.device) -> Runner: ...
    def export(self, cfg, model: nn.Module, path: Path, source: str) -> str: ...
    def describe(self, cfg) -> list[str]: ...


def transfer_hm(model: torch.nn.Module, state: dict[str, torch.Tensor], src_classes: list[str],
                dst_classes: tuple[str, ...]) -> list[str]:
    """Copy a state dict into ``model``; the ``hm`` head's rows follow the class names (classes
    the source lacks keep their fresh initialisation), and an ``hm_context`` branch the source
    lacks (a ``jde-small`` source for ``jde-small-hc``) keeps its zero-output initialisation.
    Returns the classes that were copied."""
    own = model.state_dict()
    copied = [c for c in dst_classes if c in src_classes]
    for key in ("heads.hm.weight", "heads.hm.bias", "hm_context.2.weight", "hm_context.2.bias",
                "hm8.2.weight", "hm8.2.bias"):
        if key in state and key in own:
            new = own[key].clone()
            for c in copied:
                new[dst_classes.index(c)] = state[key][src_classes.index(c)]
            state = {**state, key: new}
    for branch in ("hm_context.", "fine.", "hm8."):  # zero-output branches the source lacks
        if not any(k.startswith(branch) for k in state):
            state = {**state, **{k: v for k, v in own.items() if k.startswith(branch)}}
    problems = state_mismatch(model, state)
    if problems:
        raise AmotError(problems)
    model.load_state_dict(state)
    return copied


def _init_path(init: str) -> Path:
    if init == "synth":
        from amot_cli.detect.onnx_model import default_model_path

        return Path(default_model_path("amot-synth-s.onnx"))
    return Path(init)


def jde_arch_of(init: str) -> str:
    """The JDE architecture ``--init`` holds (``amot train``'s default ``--arch``): a checkpoint's
    recorded ``arch``; for an ONNX export the one whose neck widths, ``hm`` context width,
    stride-2 skip, stride-8 ``id`` conv (present or not) and stride-8 ``hm`` context match its weights; ``jde-small`` for
    ``none`` or a path that is not there (its error comes from :func:`initialise`)."""
    path = _init_path(init)
    if init == "none" or not path.is_file():
        return "jde-small"
    try:
        if path.suffix != ".onnx":
            return str(torch.load(path, map_location="cpu", weights_only=False).get("arch", "jde-small"))
        import onnx

        graph = onnx.load(str(path), load_external_data=False).graph
    except Exception:  # not a checkpoint / not ONNX: initialise() says so in one line
        return "jde-small"
    shapes = {i.name: tuple(i.dims) for i in graph.initializer}
    neck4 = shapes.get("model.heads.wh.weight", (0, 0))[1]
    neck = shapes.get("model.reduce.weight", (neck4, neck4))[1]
    hidden = shapes.get("model.hm_context.0.weight", (0,))[0]
    fine, id8 = "model.fine.weight" in shapes, "model.id8.weight" in shapes
    hm8 = shapes.get("model.hm8.0.weight", (0,))[0]
    return next((name for name, spec in JDE_ARCHS.items()
                 if (spec.neck, spec.hm_hidden, spec.fine, spec.neck4 or spec.neck, spec.id8, spec.hm8)
                 == (neck, hidden, fine, neck4, id8, hm8)), "jde-small")


def input_hw_of(init: str | Path) -> tuple[int, int] | None:
    """The letterbox (H, W) a model was made for: an ONNX export's ``amot.input_size``, an
    ``amot train`` checkpoint's recorded ``input_hw``; None for ``none``/``coco``, a path that
    is not there, or a file that records none (``amot train --input``'s default then applies)."""
    path = _init_path(str(init))
    if str(init) in ("none", "coco") or not path.is_file():
        return None
    try:
        if path.suffix == ".onnx":
            import onnx

            props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
            text = props.get("amot.input_size", "")
        else:
            return recorded_input_hw(read_run_checkpoint(path, "--init"))
    except Exception:  # not ONNX / not a checkpoint: initialise() says so in one line
        return None
    return _parse_hw(text)


def recorded_input_hw(checkpoint: dict) -> tuple[int, int] | None:
    """The (H, W) an ``amot train`` checkpoint dict records in its ``config`` (None if none)."""
    config = checkpoint.get("config", {})
    return _parse_hw(str(config.get("input_hw", ""))) if isinstance(config, dict) else None


def _parse_hw(text: str) -> tuple[int, int] | None:
    """'384x672' or '(384, 672)' -> (384, 672); None for anything else."""
    sizes = [int(v) for v in re.findall(r"\d+", text)]
    return (sizes[0], sizes[1]) if len(sizes) == 2 and min(sizes) > 0 else None


def initialise(cfg, model: torch.nn.Module, echo: Callable[[str], None]) -> bool:
    """Load ``cfg.init`` into a JDE ``model``; returns whether BatchNorm statistics must stay frozen."""
    if cfg.init == "none":
        return False
    path = _init_path(cfg.init)
    if cfg.init != "synth":
        if cfg.init == "coco":
            raise AmotError(f"--init coco fine-tunes the COCO NanoDet: use --arch nanodet, not {cfg.arch}")
        if not path.is_file():
            raise AmotError(f"--init {cfg.init}: no such file (use synth, coco, none, a .pt or a .onnx)")
    if path.suffix == ".onnx":
        from amot_cli.detect.onnx_model import OnnxDetector

        src_classes = list(OnnxDetector(path, threads=1).meta.classes)
        src = build(cfg.arch, len(src_classes))
        try:
            load_folded_onnx(src, str(path))
        except (KeyError, ValueError) as exc:
            raise AmotError(f"--init {path}: not an export of {cfg.arch} ({exc})") from None
        state, frozen = src.state_dict(), True
    else:
        ck = read_run_checkpoint(path, f"--init {path}")
        state = ck["model"]
        src_classes = list(ck.get("classes", cfg.classes))
        frozen = bool(ck.get("bn_frozen", False))
    try:
        copied = transfer_hm(model, state, src_classes, cfg.classes)
    except (AmotError, RuntimeError) as exc:  # RuntimeError: hm rows of another width
        raise AmotError(f"--init {path}: weights do not fit --arch {cfg.arch}: "
                        f"{str(exc).splitlines()[0]}") from None
    echo(f"init from {path}: hm rows copied for {', '.join(copied) or 'no class'}"
         + ("; BatchNorm statistics frozen (folded weights)" if frozen else ""))
    return frozen


class JdeArch:
    """The small JDE network (FairMOT heads, stride 4) with :class:`export.losses.PairLoss`."""

    loss_terms = ("hm", "wh", "reg", "giou", "neighbour_box", "wholemap", "nce", "idcls")
    pad_value = 127.5
    batchnorm = True
    BACKBONE = ("stem", "s4", "s8", "s16", "s32")

    def __init__(self, name: str) -> None:
        self.name = name

    def build(self, cfg) -> nn.Module:
        return build(self.name, len(cfg.classes))

    def criterion(self, cfg, model: nn.Module) -> nn.Module:
        from export.losses import PairLoss

        weights = torch.tensor([cfg.class_weights.get(c, 1.0) for c in cfg.classes]) if cfg.class_weights else None
        return PairLoss(model.heads["id"].out_channels, cfg.num_ids, cfg.id_classifier, cfg.tau,
                        class_weights=weights, other_class_weight=cfg.other_class_weight,
                        other_class_group=torch.tensor([c in cfg.other_class_among for c in cfg.classes])
                        if cfg.other_class_among else None, box_iou_weight=cfg.box_iou_weight,
                        neighbour_box_weight=cfg.neighbour_box_weight)

    def initialise(self, cfg, model: nn.Module, echo: Callable[[str], None]) -> bool:
        return initialise(cfg, model, echo)

    def backbone(self, model: nn.Module) -> Iterable[nn.Parameter]:
        return [p for name in self.BACKBONE for p in getattr(model, name).parameters()]

    def train_outputs(self, model: nn.Module, images: torch.Tensor) -> dict[str, torch.Tensor]:
        return model(images)

    def meta(self, cfg, model: nn.Module, source: str = "") -> ModelMeta:
        return ModelMeta(input_hw=tuple(cfg.input_hw), classes=tuple(cfg.classes), stride=4, wh_format="wh",
                         reid_dim=model.heads["id"].out_channels, source=source)

    def runner(self, model: nn.Module, device: torch.device) -> Runner:
        """(1, 3, H, W) NumPy input -> contract outputs (``hm`` after the sigmoid) as NumPy."""
        def run(x: np.ndarray) -> dict[str, np.ndarray]:
            with torch.no_grad():
                out = model(torch.from_numpy(x).to(device))
            return {k: (torch.sigmoid(v) if k == "hm" else v).float().cpu().numpy() for k, v in out.items()}
        return run

    def export(self, cfg, model: nn.Module, path: Path, source: str) -> str:
        from export.onnx_export import export_onnx

        return export_onnx(model, path, self.meta(cfg, model, source)).summary()

    def describe(self, cfg) -> list[str]:
        among = f" among {', '.join(cfg.other_class_among)}" if cfg.other_class_among else ""
        other = f", other classes' objects x{cfg.other_class_weight:g} as heatmap negatives{among}" \
            if cfg.other_class_weight != 1 else ""
        box = f" + GIoU x{cfg.box_iou_weight:g} on the centre box" if cfg.box_iou_weight else ""
        if cfg.neighbour_box_weight:
            box += f"; the box terms also at the 8 cells around each centre, x{cfg.neighbour_box_weight:g}"
        return [f"- losses: detection (focal{other}, L1 wh/reg{box}) + whole-map ReID cross-entropy (tau {cfg.tau}, both "
                f"directions) + InfoNCE among the batch's objects{' + identity classifier' if cfg.id_classifier else ''}"]


def arch_names() -> tuple[str, ...]:
    return (*JDE_ARCHS, "nanodet")


def get_arch(name: str) -> Arch:
    """The :class:`Arch` called ``name``; AmotError for an unknown one."""
    if name in JDE_ARCHS:
        return JdeArch(name)
    if name == "nanodet":
        from export.train_nanodet import NanoDetArch

        return NanoDetArch()
    raise AmotError(f"--arch {name}: choose from {', '.join(arch_names())}")


__all__ = ["Arch", "JdeArch", "arch_names", "count_parameters", "get_arch", "initialise", "input_hw_of", "jde_arch_of", "recorded_input_hw", "transfer_hm"]
