"""Annotated frames: boxes coloured by track ID, ID and class labels, short trajectory tails.

Labels are placed so they stay readable in dense scenes (:func:`place_labels`): every box and
tail is drawn first, then each label goes to the first free spot among a few around its box
(above, below, inside, beside, then stacked further up), so no label hides another.
"""
from __future__ import annotations

from collections import deque

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.model_meta import VISDRONE_NAME

FONT = cv2.FONT_HERSHEY_SIMPLEX
GRID_PX = 4          # occupancy grid of placed labels, pixels per cell
STACK_STEPS = 4      # extra spots stacked above the box when the near ones are taken


def id_colour(track_id: int) -> tuple[int, int, int]:
    """A stable, well-spread BGR colour for an ID (golden-ratio hue walk)."""
    hue = int((track_id * 0.618033988749895 % 1.0) * 179)
    hsv = np.uint8([[[hue, 220, 255]]])
    b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def _candidates(box: tuple[int, int, int, int], w: int, h: int) -> list[tuple[int, int]]:
    """Top-left corners to try for a w x h label of ``box`` (x1, y1, x2, y2), nearest first."""
    x1, y1, x2, y2 = box
    spots = [(x1, y1 - h), (x1, y2), (x1, y1), (x2 - w, y1 - h), (x2 - w, y2), (x2, y1),
             (x1 - w, y1)]
    spots += [(x1, y1 - h * (k + 2)) for k in range(STACK_STEPS)]
    spots += [(x1, y2 + h * (k + 1)) for k in range(STACK_STEPS)]
    return spots


def place_labels(boxes_xyxy: NDArray[np.integer], sizes_wh: NDArray[np.integer],
                 image_wh: tuple[int, int]) -> NDArray[np.int64]:
    """Top-left corners (M, 2) for M labels of sizes (M, 2) w, h px next to boxes (M, 4) px.

    Greedy, top of the image first: each label takes the first spot of :func:`_candidates` that
    lies inside the image and overlaps no label placed before (checked on a ``GRID_PX``
    occupancy grid, so labels end at least on distinct grid cells); else the first free spot
    once moved inside the image; when every spot is taken, the one overlapping least. Labels
    never overlap one another unless no spot is free.
    """
    iw, ih = image_wh
    m = len(boxes_xyxy)
    out = np.zeros((m, 2), np.int64)
    if m == 0:
        return out
    gw, gh = -(-iw // GRID_PX), -(-ih // GRID_PX)
    taken = np.zeros((gh + 1, gw + 1), np.int32)
    for i in np.lexsort((boxes_xyxy[:, 0], boxes_xyxy[:, 1])).tolist():
        w, h = int(sizes_wh[i, 0]), int(sizes_wh[i, 1])
        best, best_cost = None, None
        for x0, y0 in _candidates(tuple(int(v) for v in boxes_xyxy[i]), w, h):
            x = min(max(x0, 0), max(iw - w, 0))
            y = min(max(y0, 0), max(ih - h, 0))
            g = taken[y // GRID_PX:(y + h - 1) // GRID_PX + 1, x // GRID_PX:(x + w - 1) // GRID_PX + 1]
            cost = (int(g.sum()), (x, y) != (x0, y0))     # overlap first, then moved into view
            if best_cost is None or cost < best_cost:
                best, best_cost = (x, y), cost
                if cost == (0, False):
                    break
        x, y = best  # type: ignore[misc]
        taken[y // GRID_PX:(y + h - 1) // GRID_PX + 1, x // GRID_PX:(x + w - 1) // GRID_PX + 1] += 1
        out[i] = (x, y)
    return out


class Annotator:
    """Draws one frame at a time and remembers ``tail_len`` past centres per ID."""

    def __init__(self, tail_len: int = 20) -> None:
        self.tail_len = tail_len
        self.tails: dict[int, deque[tuple[int, int]]] = {}
        self._colours: dict[int, tuple[int, int, int]] = {}
        self._text_size: dict[tuple[str, float], tuple[int, int, int]] = {}

    def _colour(self, track_id: int) -> tuple[int, int, int]:
        if track_id not in self._colours:
            self._colours[track_id] = id_colour(track_id)
        return self._colours[track_id]

    def _size(self, text: str, font: float) -> tuple[int, int, int]:
        """(width, height, baseline) px of ``text`` at scale ``font`` (cached)."""
        key = (text, font)
        if key not in self._text_size:
            (tw, th), base = cv2.getTextSize(text, FONT, font, 1)
            self._text_size[key] = (tw, th, base)
        return self._text_size[key]

    def draw(self, image_bgr: NDArray[np.uint8], ids: NDArray[np.int64], boxes_xyxy: NDArray[np.float32],
             classes: NDArray[np.int32], frame_number: int) -> NDArray[np.uint8]:
        """Annotate ``image_bgr`` (H, W, 3) in place with M tracks: ids (M,), boxes (M, 4) px."""
        h, w = image_bgr.shape[:2]
        thick = max(1, round(h / 540))
        font = max(0.35, h / 1800)
        live = set()
        boxes = np.rint(np.asarray(boxes_xyxy, np.float64)).astype(np.int64).reshape(-1, 4)
        labels, sizes = [], []
        for tid, box, cls in zip(ids.tolist(), boxes, classes.tolist()):
            x1, y1, x2, y2 = box.tolist()
            colour = self._colour(tid)
            live.add(tid)
            tail = self.tails.setdefault(tid, deque(maxlen=self.tail_len))
            tail.append(((x1 + x2) // 2, (y1 + y2) // 2))
            if len(tail) > 1:
                cv2.polylines(image_bgr, [np.array(tail, np.int32)], False, colour, thick, cv2.LINE_AA)
            cv2.rectangle(image_bgr, (x1, y1), (x2, y2), colour, thick, cv2.LINE_AA)
            label = f"{tid} {VISDRONE_NAME.get(cls, cls)}"
            tw, th, base = self._size(label, font)
            labels.append((label, colour, th, base))
            sizes.append((tw + 2, th + base + 2))
        corners = place_labels(boxes, np.array(sizes, np.int64).reshape(-1, 2), (w, h))
        for (label, colour, th, base), (lw, lh), (lx, ly) in zip(labels, sizes, corners.tolist()):
            cv2.rectangle(image_bgr, (lx, ly), (lx + lw - 1, ly + lh - 1), colour, -1)
            cv2.putText(image_bgr, label, (lx + 1, ly + th + 1), FONT, font, (0, 0, 0), 1, cv2.LINE_AA)
        for tid in [t for t in self.tails if t not in live]:
            del self.tails[tid]
        cv2.putText(image_bgr, f"frame {frame_number}  tracks {len(ids)}", (8, int(24 * font / 0.5)),
                    FONT, font * 1.2, (255, 255, 255), max(1, thick), cv2.LINE_AA)
        return image_bgr
