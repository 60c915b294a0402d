"""Annotated frames: boxes coloured by track ID, ID and class labels, short trajectory tails."""
from __future__ import annotations

from collections import deque

import cv2
import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.model_meta import VISDRONE_NAME


def id_colour(track_id: int) -> tuple[int, int, int]:
    """A stable, well-spread BGR colour for an ID (golden-ratio hue walk)."""
    hue = int((track_id * 0.618033988749895 % 1.0) * 179)
    hsv = np.uint8([[[hue, 220, 255]]])
    b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


class Annotator:
    """Draws one frame at a time and remembers ``tail_len`` past centres per ID."""

    def __init__(self, tail_len: int = 20) -> None:
        self.tail_len = tail_len
        self.tails: dict[int, deque[tuple[int, int]]] = {}
        self._colours: dict[int, tuple[int, int, int]] = {}

    def _colour(self, track_id: int) -> tuple[int, int, int]:
        if track_id not in self._colours:
            self._colours[track_id] = id_colour(track_id)
        return self._colours[track_id]

    def draw(self, image_bgr: NDArray[np.uint8], ids: NDArray[np.int64], boxes_xyxy: NDArray[np.float32],
             classes: NDArray[np.int32], frame_number: int) -> NDArray[np.uint8]:
        """Annotate ``image_bgr`` (H, W, 3) in place with M tracks: ids (M,), boxes (M, 4) px."""
        h = image_bgr.shape[0]
        thick = max(1, round(h / 540))
        font = max(0.35, h / 1800)
        live = set()
        for tid, box, cls in zip(ids.tolist(), boxes_xyxy, classes.tolist()):
            x1, y1, x2, y2 = (int(round(v)) for v in box)
            colour = self._colour(tid)
            live.add(tid)
            tail = self.tails.setdefault(tid, deque(maxlen=self.tail_len))
            tail.append(((x1 + x2) // 2, (y1 + y2) // 2))
            if len(tail) > 1:
                cv2.polylines(image_bgr, [np.array(tail, np.int32)], False, colour, thick, cv2.LINE_AA)
            cv2.rectangle(image_bgr, (x1, y1), (x2, y2), colour, thick, cv2.LINE_AA)
            label = f"{tid} {VISDRONE_NAME.get(cls, cls)}"
            (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, font, 1)
            ty = y1 - 2 if y1 - th - base - 2 > 0 else y2 + th + 2
            cv2.rectangle(image_bgr, (x1, ty - th - 2), (x1 + tw + 2, ty + base - 2), colour, -1)
            cv2.putText(image_bgr, label, (x1 + 1, ty - 2), cv2.FONT_HERSHEY_SIMPLEX, font, (0, 0, 0), 1,
                        cv2.LINE_AA)
        for tid in [t for t in self.tails if t not in live]:
            del self.tails[tid]
        cv2.putText(image_bgr, f"frame {frame_number}  tracks {len(ids)}", (8, int(24 * font / 0.5)),
                    cv2.FONT_HERSHEY_SIMPLEX, font * 1.2, (255, 255, 255), max(1, thick), cv2.LINE_AA)
        return image_bgr
