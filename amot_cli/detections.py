"""The data passed from the detector to the tracker, one frame at a time.

Both classes validate what they are given (one ``ValueError`` naming the field, never an
``IndexError`` deep inside the tracker) and own their arrays: a caller may reuse its buffers
for the next frame without changing what the tracker saw.
"""
from __future__ import annotations

from dataclasses import InitVar, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: rows / columns whose L2 norm is this far from 1 are re-normalised (FairMOT normalises too)
UNIT_TOL = 1e-4


def _as_array(value: ArrayLike, name: str, dtype: type, ndim: int, width: int | None = None
              ) -> NDArray[Any]:
    """A fresh C-contiguous copy of ``value`` as ``dtype`` with ``ndim`` dims (``width``
    columns when given); empty input becomes an empty array of that shape."""
    try:
        arr = np.array(value, dtype=np.float64 if dtype is np.int32 else dtype, copy=True)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not a numeric array") from None
    if arr.size == 0 and arr.ndim != ndim:
        arr = arr.reshape((0,) if ndim == 1 else (0, width or 0))
    if arr.ndim != ndim or (width is not None and arr.shape[1] != width):
        want = "(N,)" if ndim == 1 else f"(N, {width if width is not None else 'D'})"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        row = int(np.flatnonzero(~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1))[0])
        raise ValueError(f"{name}: row {row} is not finite (NaN or inf)")
    if dtype is np.int32:
        if (arr != np.round(arr)).any():
            raise ValueError(f"{name}: class ids must be integers")
        return np.ascontiguousarray(arr, dtype=np.int32)
    return np.ascontiguousarray(arr)


def _unit_rows(x: NDArray[np.float32], name: str) -> NDArray[np.float32]:
    """(N, D) -> (N, D) with unit-L2 rows (all-zero rows stay zero), in place on ``x``."""
    if x.shape[1] == 0 or x.shape[0] == 0:
        return x
    norms = np.sqrt(np.einsum("nd,nd->n", x, x, dtype=np.float64))
    off = (np.abs(norms - 1.0) > UNIT_TOL) & (norms > 0)
    if off.any():
        x[off] /= norms[off, None].astype(np.float32)
    return x


@dataclass
class Detections:
    """N detections of one frame, in original-image pixels.

    boxes_xyxy: (N, 4) float32, x1 y1 x2 y2 image pixels (x2 > x1, y2 > y1).
    scores: (N,) float32 detector confidences in [0, 1].
    classes: (N,) int32 class ids -- VisDrone category ids (SPEC "Outputs") for amot's own
        models, any integers for your own detector (tracking runs per class); None: all -1.
    embeddings: (N, D) float32 L2-normalised ReID vectors (E^t at each centre cell); rows that
        are not unit length are re-normalised. None: no appearance, (N, 0) -- the tracker then
        matches by IoU only (its stage-1 appearance cost is 1 for every pair).

    Arrays are copied and checked on construction: wrong shapes, mismatched lengths, NaN/inf
    values, inverted boxes or scores outside [0, 1] raise a ``ValueError`` naming the field.
    """

    boxes_xyxy: NDArray[np.float32]
    scores: NDArray[np.float32]
    classes: NDArray[np.int32] | None = None
    embeddings: NDArray[np.float32] | None = None

    def __post_init__(self) -> None:
        boxes = _as_array(self.boxes_xyxy, "Detections.boxes_xyxy", np.float32, 2, 4)
        n = len(boxes)
        scores = _as_array(self.scores, "Detections.scores", np.float32, 1)
        classes = (np.full(n, -1, np.int32) if self.classes is None else
                   _as_array(self.classes, "Detections.classes", np.int32, 1))
        emb = (np.zeros((n, 0), np.float32) if self.embeddings is None else
               _as_array(self.embeddings, "Detections.embeddings", np.float32, 2))
        for name, arr in (("scores", scores), ("classes", classes), ("embeddings", emb)):
            if len(arr) != n:
                raise ValueError(f"Detections.{name}: {len(arr)} rows, but boxes_xyxy has {n}")
        bad = np.flatnonzero((boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1]))
        if bad.size:
            raise ValueError(f"Detections.boxes_xyxy: row {int(bad[0])} {boxes[bad[0]].tolist()} has "
                             "x2 <= x1 or y2 <= y1 (boxes are x1, y1, x2, y2 image pixels)")
        bad = np.flatnonzero((scores < 0) | (scores > 1))
        if bad.size:
            raise ValueError(f"Detections.scores: row {int(bad[0])} is {float(scores[bad[0]])}, "
                             "scores must be in [0, 1]")
        self.boxes_xyxy, self.scores, self.classes = boxes, scores, classes
        self.embeddings = _unit_rows(emb, "Detections.embeddings")

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    @property
    def reid_dim(self) -> int:
        """D, the embedding length (0: no appearance)."""
        return int(self.embeddings.shape[1])  # type: ignore[union-attr]

    @classmethod
    def empty(cls, reid_dim: int = 128) -> "Detections":
        return cls(np.zeros((0, 4), np.float32), np.zeros(0, np.float32),
                   np.zeros(0, np.int32), np.zeros((0, reid_dim), np.float32))

    def subset(self, index: NDArray[np.bool_] | NDArray[np.intp]) -> "Detections":
        return Detections(self.boxes_xyxy[index], self.scores[index],
                          self.classes[index],  # type: ignore[index]
                          self.embeddings[index])  # type: ignore[index]


@dataclass
class ReidFrame:
    """One frame's dense ReID map, laid out for the (M x D) @ (D x HW) response matmul.

    reid_map_dhw: (D, H*W) float32, each column L2-normalised (E^t, stride-4 map, row-major
        over cells: index = y * map_w + x).
    reg_2hw: (2, H*W) float32 sub-cell centre offsets (x, y) in feature cells, same layout.
    map_hw: (H, W) of the feature map.
    stride: input pixels per feature cell.
    ratio, pad_x, pad_y: letterbox mapping; image_xy = ((cell_xy + reg) * stride - pad) / ratio.
    normalised: False (the default) copies both maps, checks shapes and values and
        re-normalises the columns (one pass over the map); True trusts the caller (as the
        detector does): columns already unit length and neither array modified afterwards.

    A frame is read-only once built: the tracker keeps the previous frame (the backward AMC
    direction) and ``derived`` caches data computed from the map (the response summary, shared
    by the forward direction at t and the backward one at t+1).
    """

    reid_map_dhw: NDArray[np.float32]
    reg_2hw: NDArray[np.float32]
    map_hw: tuple[int, int]
    stride: int = 4
    ratio: float = 1.0
    pad_x: float = 0.0
    pad_y: float = 0.0
    normalised: InitVar[bool] = False
    derived: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self, normalised: bool) -> None:
        try:
            h, w = (int(v) for v in self.map_hw)
        except (TypeError, ValueError):
            raise ValueError(f"ReidFrame.map_hw: expected (H, W), got {self.map_hw!r}") from None
        self.map_hw = (h, w)
        if normalised:
            return
        if h <= 0 or w <= 0:
            raise ValueError(f"ReidFrame.map_hw: {self.map_hw} must be positive")
        for name in ("stride", "ratio"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) <= 0:
                raise ValueError(f"ReidFrame.{name}: {getattr(self, name)} must be a positive number")
        if not (np.isfinite(self.pad_x) and np.isfinite(self.pad_y)):
            raise ValueError("ReidFrame.pad_x / pad_y must be finite")
        emap = np.asarray(self.reid_map_dhw)
        if emap.ndim == 3 and emap.shape[1:] == (h, w):
            emap = emap.reshape(emap.shape[0], h * w)
        if emap.ndim != 2 or emap.shape[1] != h * w or emap.shape[0] == 0:
            raise ValueError(f"ReidFrame.reid_map_dhw: expected shape (D, {h}*{w}={h * w}), "
                             f"got {tuple(emap.shape)}")
        reg = np.asarray(self.reg_2hw)
        if reg.ndim == 3 and reg.shape[1:] == (h, w):
            reg = reg.reshape(reg.shape[0], h * w)
        if reg.shape != (2, h * w):
            raise ValueError(f"ReidFrame.reg_2hw: expected shape (2, {h * w}), got {tuple(reg.shape)}")
        if not np.isfinite(reg).all():
            raise ValueError("ReidFrame.reg_2hw: contains NaN or inf")
        emap = emap.astype(np.float32, copy=False)
        norms = np.sqrt(np.einsum("dn,dn->n", emap, emap, dtype=np.float64))
        if not np.isfinite(norms).all():
            raise ValueError(f"ReidFrame.reid_map_dhw: cell {int(np.flatnonzero(~np.isfinite(norms))[0])}"
                             " contains NaN or inf")
        np.maximum(norms, 1e-12, out=norms)
        self.reid_map_dhw = np.divide(emap, norms.astype(np.float32), dtype=np.float32)
        self.reg_2hw = np.array(reg, dtype=np.float32, order="C")

    @property
    def reid_dim(self) -> int:
        return int(self.reid_map_dhw.shape[0])

    def cells_to_image(self, flat_index: NDArray[np.intp]) -> NDArray[np.float32]:
        """(K,) flat cell indices -> (K, 2) image-pixel centres, sub-cell ``reg`` included."""
        map_w = self.map_hw[1]
        ys, xs = np.divmod(np.asarray(flat_index, dtype=np.intp), map_w)
        cx = (xs + self.reg_2hw[0, flat_index]) * self.stride
        cy = (ys + self.reg_2hw[1, flat_index]) * self.stride
        return np.stack([(cx - self.pad_x) / self.ratio, (cy - self.pad_y) / self.ratio],
                        axis=1).astype(np.float32)

    def image_to_cells(self, points_px: NDArray[np.floating]) -> NDArray[np.intp]:
        """(K, 2) image-pixel (x, y) -> (K,) flat index of the cell holding each point (clipped
        to the map; non-finite points -> cell 0). The inverse of :meth:`cells_to_image` up to
        the sub-cell offset."""
        p = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
        h, w = self.map_hw
        gx = np.floor((p[:, 0] * self.ratio + self.pad_x) / self.stride)
        gy = np.floor((p[:, 1] * self.ratio + self.pad_y) / self.stride)
        gx = np.clip(np.nan_to_num(gx), 0, w - 1).astype(np.intp)
        gy = np.clip(np.nan_to_num(gy), 0, h - 1).astype(np.intp)
        return gy * w + gx


def check_frame_inputs(detections: Detections, reid: ReidFrame | None,
                       image_hw: tuple[int, int] | None, track_dim: int | None = None
                       ) -> tuple[Detections, tuple[int, int] | None]:
    """Check one frame's tracker inputs against each other; returns (detections, image_hw).

    The embeddings must have the ReID map's D (and the live tracks' ``track_dim``); a frame
    without detections may carry any D. image_hw: (H, W) positive pixels, or None.
    """
    if not isinstance(detections, Detections):
        raise ValueError(f"detections: expected amot_cli.Detections, got {type(detections).__name__}")
    if reid is not None and not isinstance(reid, ReidFrame):
        raise ValueError(f"reid: expected amot_cli.ReidFrame or None, got {type(reid).__name__}")
    want = reid.reid_dim if reid is not None else track_dim
    if len(detections) == 0 and want is not None and detections.reid_dim != want:
        detections = Detections.empty(want)
    if reid is not None and detections.reid_dim != reid.reid_dim:
        raise ValueError(f"detections.embeddings: D={detections.reid_dim}, but the ReID map has "
                         f"D={reid.reid_dim} channels (embeddings are the map's vectors at the "
                         "detection centres)")
    if track_dim is not None and detections.reid_dim != track_dim:
        raise ValueError(f"detections.embeddings: D={detections.reid_dim}, but this tracker's tracks "
                         f"have D={track_dim} (one detector per sequence; Tracker.reset() between)")
    if image_hw is not None:
        try:
            h, w = (int(v) for v in image_hw)
        except (TypeError, ValueError):
            raise ValueError(f"image_hw: expected (height, width) in pixels, got {image_hw!r}") from None
        if h <= 0 or w <= 0:
            raise ValueError(f"image_hw: {image_hw!r} must be positive (height, width) pixels")
        image_hw = (h, w)
    return detections, image_hw
