"""The data passed from the detector to the tracker, one frame at a time."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass
class Detections:
    """N detections of one frame, in original-image pixels.

    boxes_xyxy: (N, 4) float32, x1 y1 x2 y2 image pixels.
    scores: (N,) float32 in [0, 1].
    classes: (N,) int32 VisDrone category ids (SPEC "Outputs").
    embeddings: (N, D) float32, L2-normalised ReID vectors (E^t at each centre cell).
    """

    boxes_xyxy: NDArray[np.float32]
    scores: NDArray[np.float32]
    classes: NDArray[np.int32]
    embeddings: NDArray[np.float32]

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    @classmethod
    def empty(cls, reid_dim: int = 128) -> "Detections":
        return cls(np.zeros((0, 4), np.float32), np.zeros(0, np.float32),
                   np.zeros(0, np.int32), np.zeros((0, reid_dim), np.float32))

    def subset(self, index: NDArray[np.bool_] | NDArray[np.intp]) -> "Detections":
        return Detections(self.boxes_xyxy[index], self.scores[index], self.classes[index],
                          self.embeddings[index])


@dataclass
class ReidFrame:
    """One frame's dense ReID map, laid out for the (M x D) @ (D x HW) response matmul.

    reid_map_dhw: (D, H*W) float32, each column L2-normalised (E^t, stride-4 map, row-major
        over cells: index = y * map_w + x).
    reg_2hw: (2, H*W) float32 sub-cell centre offsets (x, y) in feature cells, same layout.
    map_hw: (H, W) of the feature map.
    stride: input pixels per feature cell.
    ratio, pad_x, pad_y: letterbox mapping; image_xy = ((cell_xy + reg) * stride - pad) / ratio.
    """

    reid_map_dhw: NDArray[np.float32]
    reg_2hw: NDArray[np.float32]
    map_hw: tuple[int, int]
    stride: int = 4
    ratio: float = 1.0
    pad_x: float = 0.0
    pad_y: float = 0.0

    def cells_to_image(self, flat_index: NDArray[np.intp]) -> NDArray[np.float32]:
        """(K,) flat cell indices -> (K, 2) image-pixel centres, sub-cell ``reg`` included."""
        map_w = self.map_hw[1]
        ys, xs = np.divmod(np.asarray(flat_index, dtype=np.intp), map_w)
        cx = (xs + self.reg_2hw[0, flat_index]) * self.stride
        cy = (ys + self.reg_2hw[1, flat_index]) * self.stride
        return np.stack([(cx - self.pad_x) / self.ratio, (cy - self.pad_y) / self.ratio],
                        axis=1).astype(np.float32)
