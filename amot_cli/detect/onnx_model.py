"""Run a contract ONNX model (SPEC "The ONNX model contract") with onnxruntime.

:class:`OnnxDetector` reads everything it needs from the model file's metadata, picks the
head family's decoder (``amot.head``, :mod:`amot_cli.detect.heads`), asks the session only for
the outputs that family reads (+ ``id`` when the graph has one), and exposes the three stages
separately (pre-process, network, decode) so a pipeline can time each.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from amot_cli.detect.heads import family
from amot_cli.detect.model_meta import DROPPED, VISDRONE_NAME, ModelMeta
from amot_cli.detect.preprocess import Letterbox, preprocess
from amot_cli.detections import Detections, ReidFrame
from amot_cli.errors import AmotError

DEFAULT_MODEL_NAME = "amot-synth-s-int8.onnx"


def model_dirs() -> list[Path]:
    """Where bundled models are looked for: $AMOT_MODEL_DIR, the source tree's ``models/``, and
    ``<prefix>/share/amot/models`` (where a wheel installs them)."""
    dirs = [Path(os.environ["AMOT_MODEL_DIR"])] if os.environ.get("AMOT_MODEL_DIR") else []
    dirs.append(Path(__file__).resolve().parents[2] / "models")
    dirs.append(Path(sys.prefix) / "share" / "amot" / "models")
    return dirs


def default_model_path(name: str = DEFAULT_MODEL_NAME) -> Path:
    """The bundled default model (int8); a one-line error if the install lacks it."""
    for d in model_dirs():
        if (d / name).is_file():
            return d / name
    raise AmotError(f"bundled model {name} not found (looked in {', '.join(map(str, model_dirs()))}); "
                    "pass --model")


def available_providers() -> list[str]:
    import onnxruntime as ort

    return list(ort.get_available_providers())


def resolve_providers(names: list[str] | None) -> list[str]:
    """User provider names ('cpu', 'cuda', or full names) -> onnxruntime provider list."""
    avail = available_providers()
    if not names:
        return ["CPUExecutionProvider"]
    alias = {"cpu": "CPUExecutionProvider", "cuda": "CUDAExecutionProvider",
             "tensorrt": "TensorrtExecutionProvider", "coreml": "CoreMLExecutionProvider",
             "openvino": "OpenVINOExecutionProvider", "dml": "DmlExecutionProvider"}
    out = []
    for n in names:
        full = alias.get(n.lower(), n)
        if full not in avail:
            raise AmotError(f"onnxruntime provider {n!r} is not available here (available: {', '.join(avail)})")
        out.append(full)
    if "CPUExecutionProvider" not in out:
        out.append("CPUExecutionProvider")
    return out


def parse_hw(text: str) -> tuple[int, int]:
    """'384x672' -> (384, 672) (height x width), both multiples of 32."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise AmotError(f"bad input size {text!r}: expected HEIGHTxWIDTH such as 608x1088") from None
    if h <= 0 or w <= 0 or h % 32 or w % 32:
        raise AmotError(f"bad input size {text!r}: height and width must be positive multiples of 32")
    return h, w


def class_mask_for(meta: ModelMeta, names: list[str]) -> NDArray[np.bool_]:
    """(C,) bool of the model classes selected by ``names``: each name is a VisDrone category
    name as the outputs report it (``pedestrian``, ``car``, ...: every model class mapped to
    it) or one of the model's own class names (``amot.classes``). AmotError on any other."""
    cats = meta.category_ids
    mask = np.zeros(len(meta.classes), bool)
    unknown = []
    for name in names:
        hit = [i for i, (c, cid) in enumerate(zip(meta.classes, cats))
               if c == name or (cid != DROPPED and VISDRONE_NAME.get(cid) == name)]
        if not hit:
            unknown.append(name)
        mask[hit] = True
    if unknown:
        visdrone = list(dict.fromkeys(VISDRONE_NAME[c] for c in cats if c != DROPPED))
        extra = [c for c in meta.classes if c not in visdrone]
        more = f"; model names: {', '.join(extra[:12])}{', ...' if len(extra) > 12 else ''}" if extra else ""
        raise AmotError(f"class(es) {', '.join(unknown)} not in the model's classes "
                        f"({', '.join(visdrone)}{more})")
    return mask


class OnnxDetector:
    """A contract model in an onnxruntime session.

    input_hw: override of the letterbox size (H, W); class_names: keep only these classes
    (VisDrone names or the model's own, see :func:`class_mask_for`). ``has_appearance``: the
    graph has an ``id`` map (else embeddings are (N, 0) and the ReID frame is None).
    """

    def __init__(self, model_path: str | os.PathLike[str] | None = None, providers: list[str] | None = None,
                 threads: int | None = None, input_hw: tuple[int, int] | None = None,
                 min_score: float = 0.1, top_k: int = 200, class_names: list[str] | None = None) -> None:
        import onnxruntime as ort

        path = Path(model_path) if model_path else default_model_path()
        if not path.is_file():
            raise AmotError(f"{path}: model file not found")
        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        if threads:
            opts.intra_op_num_threads = int(threads)
            opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=resolve_providers(providers))
        except AmotError:
            raise
        except Exception as exc:  # onnxruntime raises its own exception types for bad files
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise AmotError(f"{path}: not a usable ONNX model ({first[:200]})") from None
        self.path = path
        self.meta = ModelMeta.from_props(dict(self.session.get_modelmeta().custom_metadata_map), str(path))
        self.head = family(self.meta)
        graph_outputs = [o.name for o in self.session.get_outputs()]
        try:
            needed = self.head.needed_outputs(self.meta, graph_outputs)
        except AmotError as exc:
            raise AmotError(f"{path}: {exc}") from None
        self.has_appearance = "id" in graph_outputs
        if self.has_appearance and self.meta.appearance_stride is None:
            raise AmotError(f"{path}: the model has an 'id' output but neither amot.id_stride "
                            "nor amot.stride")
        self.output_names = list(needed) + (["id"] if self.has_appearance else [])
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or inputs[0].name != "images":
            raise AmotError(f"{path}: the model must have one input named 'images'")
        self.input_hw = input_hw or self.meta.input_hw
        fixed = inputs[0].shape[2:]
        if input_hw and all(isinstance(d, int) for d in fixed) and tuple(fixed) != tuple(input_hw):
            raise AmotError(f"{path}: the model has a fixed input size {fixed[0]}x{fixed[1]}")
        self.min_score, self.top_k = min_score, top_k
        self.class_mask = class_mask_for(self.meta, class_names) if class_names else None
        self._meta_run = ModelMeta(**{**self.meta.__dict__, "input_hw": self.input_hw})

    def preprocess(self, image_bgr: NDArray[np.uint8]) -> tuple[NDArray[np.float32], Letterbox]:
        return preprocess(image_bgr, self._meta_run)

    def run(self, tensor: NDArray[np.float32]) -> dict[str, NDArray[np.float32]]:
        values = self.session.run(self.output_names, {"images": tensor})
        return dict(zip(self.output_names, values))

    def decode(self, outputs: dict[str, NDArray[np.float32]], lb: Letterbox,
               image_hw: tuple[int, int]) -> tuple[Detections, ReidFrame | None]:
        return self.head.decode(outputs, self._meta_run, lb, image_hw, self.min_score, self.top_k,
                                self.class_mask)

    def detect(self, image_bgr: NDArray[np.uint8]) -> tuple[Detections, ReidFrame | None]:
        """One frame (H, W, 3) BGR -> (detections, ReID frame)."""
        tensor, lb = self.preprocess(image_bgr)
        return self.decode(self.run(tensor), lb, image_bgr.shape[:2])
