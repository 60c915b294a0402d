"""Loading FairMOT / AMOT checkpoints into :class:`export.dla34.DLASeg`.

A checkpoint is either FairMOT's training dict ``{"epoch", "state_dict", "optimizer"}`` or
a bare state dict. Keys may carry DataParallel's ``module.`` prefix; the unused ImageNet
classifier ``base.fc.*`` is dropped. Head widths (classes of ``hm``, 2- or 4-channel
``wh``, ReID dim of ``id``) are read from the weights themselves.
"""
from __future__ import annotations

import pickle
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from amot_cli.errors import AmotError
from export.dla34 import DLASeg, build_dla34

_DROPPED_PREFIXES = ("base.fc.",)
_SHOW = 5  # how many offending keys an error message lists per kind


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A model with its weights loaded, plus what the checkpoint said about itself."""

    model: DLASeg
    heads: dict[str, int]
    epoch: int | None
    dropped: tuple[str, ...]  # keys present in the file but deliberately ignored
    note: str  # e.g. that the file needed weights_only=False


def read_state_dict(path: str | Path) -> tuple[dict[str, Tensor], int | None, str]:
    """Read ``path`` -> (state dict with ``module.`` stripped, epoch or None, note).

    Tries ``torch.load(weights_only=True)`` first; only a file that needs arbitrary
    unpickling (old checkpoints with pickled optimizer objects) falls back to
    ``weights_only=False``, and the note says so. Only load files you trust.
    """
    path = Path(path)
    if not path.is_file():
        raise AmotError(f"checkpoint not found: {path}")
    note = ""
    try:
        obj: Any = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, AttributeError, TypeError) as exc:
        note = (f"{path.name}: safe (weights_only) loading failed ({type(exc).__name__}); "
                "loaded with weights_only=False")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                obj = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as exc2:  # noqa: BLE001 - any failure means "not a checkpoint"
            raise AmotError(f"cannot read checkpoint {path}: {exc2}") from None
    epoch = None
    if isinstance(obj, Mapping) and "state_dict" in obj:
        epoch = obj.get("epoch")
        obj = obj["state_dict"]
    if isinstance(obj, nn.Module):
        obj = obj.state_dict()
    if not isinstance(obj, Mapping) or not all(isinstance(v, Tensor) for v in obj.values()):
        raise AmotError(f"{path}: not a FairMOT/AMOT checkpoint (no state_dict of tensors)")
    state = {(k[len("module."):] if k.startswith("module.") else k): v for k, v in obj.items()}
    return state, (int(epoch) if isinstance(epoch, int) else None), note


def infer_heads(state: Mapping[str, Tensor]) -> dict[str, int]:
    """Head name -> output channels, from the last conv of each head (``<head>.2.weight``
    with ``head_conv`` > 0, else ``<head>.weight``). Needs hm, wh, reg and id."""
    heads: dict[str, int] = {}
    for head in ("hm", "wh", "id", "reg"):
        w = state.get(f"{head}.2.weight", state.get(f"{head}.weight"))
        if w is not None and w.dim() == 4:
            heads[head] = int(w.shape[0])
    missing = [h for h in ("hm", "wh", "id", "reg") if h not in heads]
    if missing:
        raise AmotError(f"checkpoint has no {', '.join(missing)} head(s): not a FairMOT-style "
                        "JDE checkpoint (expected keys like 'hm.2.weight')")
    if heads["wh"] not in (2, 4):
        raise AmotError(f"checkpoint 'wh' head has {heads['wh']} channels; expected 2 or 4")
    if heads["reg"] != 2:
        raise AmotError(f"checkpoint 'reg' head has {heads['reg']} channels; expected 2")
    return heads


def _listing(title: str, items: list[str]) -> str:
    shown = ", ".join(items[:_SHOW]) + (", ..." if len(items) > _SHOW else "")
    return f"{len(items)} {title} ({shown})"


def state_mismatch(model: nn.Module, state: Mapping[str, Tensor]) -> str:
    """'' when ``state`` fits ``model`` key for key and shape for shape; else one line naming
    the first few missing keys, unexpected keys and shape mismatches, with counts."""
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
              for k in own if k in state and hasattr(state[k], "shape") and state[k].shape != own[k].shape]
    return "; ".join(_listing(t, items) for t, items in (("missing keys", missing),
                                                         ("unexpected keys", unexpected),
                                                         ("shape mismatches", shapes)) if items)


def apply_state_dict(model: nn.Module, state: Mapping[str, Tensor], where: str,
                     arch: str = "the DLA-34 architecture") -> None:
    """Load ``state`` strictly into ``model``; a mismatch raises one AmotError (:func:`state_mismatch`)."""
    problems = state_mismatch(model, state)
    if problems:
        raise AmotError(f"{where} does not match {arch}: {problems}")
    model.load_state_dict(state, strict=True)


def read_run_checkpoint(path: str | Path, what: str) -> dict[str, Any]:
    """An ``amot train`` checkpoint (``last.pt``/``best.pt``: a dict with ``model``, the state
    dict, and the run's ``arch``, ``classes``, ``step``...) or a bare state dict (returned as
    ``{"model": it}``). ``what`` names the file in the one-line AmotError for anything else
    (a damaged or foreign file). Unpickles arbitrary objects: only load files you trust."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obj: Any = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any failure means "not a checkpoint"
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise AmotError(f"{what}: {path} is not a readable torch checkpoint ({first[:160]})") from None
    if isinstance(obj, Mapping) and isinstance(obj.get("model"), Mapping):
        ck = dict(obj)
    elif isinstance(obj, Mapping) and obj and all(isinstance(v, Tensor) for v in obj.values()):
        ck = {"model": dict(obj)}
    else:
        raise AmotError(f"{what}: {path} is not an amot train checkpoint (no 'model' state dict)")
    if not all(isinstance(v, Tensor) for v in ck["model"].values()):
        raise AmotError(f"{what}: {path} is not an amot train checkpoint (its 'model' holds non-tensors)")
    return ck


def load_checkpoint(path: str | Path, heads: Mapping[str, int] | None = None,
                    head_conv: int = 256) -> LoadedCheckpoint:
    """Build a DLA-34 ``DLASeg`` and load a FairMOT/AMOT checkpoint into it (eval mode).

    ``heads`` defaults to what the checkpoint's shapes say (see :func:`infer_heads`); pass
    it to insist on a layout, e.g. ``{"hm": 10, "wh": 2, "id": 128, "reg": 2}``.
    Raises :class:`AmotError` on unreadable files or any key/shape mismatch.
    """
    state, epoch, note = read_state_dict(path)
    dropped = tuple(k for k in state if k.startswith(_DROPPED_PREFIXES))
    state = {k: v for k, v in state.items() if not k.startswith(_DROPPED_PREFIXES)}
    found = infer_heads(state)
    heads = dict(found if heads is None else heads)
    model = build_dla34(heads, head_conv=head_conv)
    apply_state_dict(model, state, f"checkpoint {Path(path).name}")
    return LoadedCheckpoint(model=model.eval(), heads=heads, epoch=epoch, dropped=dropped,
                            note=note)
