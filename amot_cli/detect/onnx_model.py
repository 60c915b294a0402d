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
from amot_cli.detect.preprocess import Letterbox, input_lut, preprocess
from amot_cli.detections import Detections, ReidFrame
from amot_cli.errors import AmotError
from amot_cli.sizes import parse_wh

#: bundled model short names (``--model NAME``, ``Detector(NAME)``) -> (file in a model dir,
#: what it is for). ``models/README.md`` is the card of each.
BUNDLED: dict[str, tuple[str, str]] = {
    "coco": ("amot-coco-nanodet-int8.onnx",
             "your own footage: NanoDet trained on COCO (person, bicycle, car, motorcycle, bus, "
             "truck) + an appearance map that works on real pixels"),
    "synth": ("amot-synth-s-int8.onnx",
              "the synthetic benchmark only (amot synth scenes); it has never seen real pixels"),
    "synth-fp32": ("amot-synth-s.onnx", "the same as synth, float"),
}
BUNDLED_MODELS = {name: file for name, (file, _) in BUNDLED.items()}
DEFAULT_MODEL = "coco"
DEFAULT_MODEL_NAME = BUNDLED_MODELS[DEFAULT_MODEL]


def model_dirs() -> list[Path]:
    """Where bundled models are looked for: $AMOT_MODEL_DIR, the source tree's ``models/``, and
    ``<prefix>/share/amot/models`` (where a wheel installs them)."""
    dirs = [Path(os.environ["AMOT_MODEL_DIR"])] if os.environ.get("AMOT_MODEL_DIR") else []
    dirs.append(Path(__file__).resolve().parents[2] / "models")
    dirs.append(Path(sys.prefix) / "share" / "amot" / "models")
    return dirs


def default_model_path(name: str = DEFAULT_MODEL_NAME) -> Path:
    """The bundled model file ``name`` (default: the int8 default); a one-line error if the
    install lacks it."""
    for d in model_dirs():
        if (d / name).is_file():
            return d / name
    raise AmotError(f"bundled model {name} not found (looked in {', '.join(map(str, model_dirs()))}); "
                    "pass --model")


def resolve_model(model: str | os.PathLike[str] | None) -> Path:
    """The one place model names are resolved: None -> the default bundled model (``coco``), a
    bundled short name (``BUNDLED``: ``coco``, ``synth``, ``synth-fp32``) -> its file, anything
    else -> a path to an ONNX file (which must exist)."""
    if model is None:
        model = DEFAULT_MODEL
    text = os.fspath(model)
    if text in BUNDLED_MODELS and not Path(text).is_file():
        return default_model_path(BUNDLED_MODELS[text])
    path = Path(text).expanduser()
    if not path.is_file():
        names = ", ".join(BUNDLED_MODELS)
        what = "is a folder, not a model file" if path.is_dir() else "model file not found"
        raise AmotError(f"{path}: {what} (bundled model names: {names})")
    return path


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


def parse_input_size(text: str, model_hw: tuple[int, int] | None = None) -> tuple[int, int]:
    """``--input-size WIDTHxHEIGHT`` (amot's one size convention, e.g. 672x384) -> (H, W),
    both multiples of 32. A portrait size for a landscape model (``model_hw``) is refused as the
    HEIGHTxWIDTH mistake it almost always is."""
    w, h = parse_wh(text, "--input-size", multiple_of=32)
    if model_hw is not None and h > w and model_hw[1] > model_hw[0]:
        raise AmotError(f"--input-size {text}: sizes are WIDTHxHEIGHT, so this is {w} wide and {h} "
                        f"high (portrait) for a landscape model ({model_hw[1]}x{model_hw[0]}); "
                        f"did you mean {h}x{w}?")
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
    """A contract model in an onnxruntime session (the public name is ``amot_cli.Detector``).

    model: None (the bundled default), a bundled model name (``resolve_model``), or a path
    to a contract ONNX file. providers: onnxruntime providers ("cpu", "cuda", ... or full
    names; default CPU). threads: onnxruntime intra-op threads (default: all cores).
    input_hw: letterbox size (H, W) pixels instead of the model's ``amot.input_size``.
    min_score, top_k: detection candidates kept by the decoder. class_names: keep only these
    classes (VisDrone names or the model's own, see :func:`class_mask_for`).
    ``has_appearance``: the graph has an ``id`` map (else embeddings are (N, 0) and the ReID
    frame is None). A missing or unusable model raises ``AmotError`` (one line).
    """

    def __init__(self, model: str | os.PathLike[str] | None = None, providers: list[str] | None = None,
                 threads: int | None = None, input_hw: tuple[int, int] | None = None,
                 min_score: float = 0.1, top_k: int = 200, class_names: list[str] | None = None) -> None:
        import onnxruntime as ort

        path = resolve_model(model)
        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        if threads:
            opts.intra_op_num_threads = int(threads)
            opts.inter_op_num_threads = 1
        # idle intra-op workers sleep instead of spinning: amot's decode, head-decoding /
        # association and encode threads run beside the network and need those cores
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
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
        # outputs' channels against the metadata: at load where the graph fixes them, else on
        # the first frame's outputs (``decode``); never again per frame
        self._check_channels = getattr(self.head, "check_channels", None)
        if self._check_channels is not None:
            shapes = {o.name: o.shape[1] if len(o.shape) > 1 else None for o in self.session.get_outputs()}
            self._channels_unchecked = any(not isinstance(shapes.get(n), int) for n in self.output_names)
            self._check_outputs(shapes)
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
        self._input_lut = input_lut(self._meta_run)

    def preprocess(self, image_bgr: NDArray[np.uint8]) -> tuple[NDArray[np.float32], Letterbox]:
        """(H, W, 3) BGR uint8 frame -> ((1, 3, h, w) input tensor, letterbox mapping)."""
        return preprocess(check_frame(image_bgr), self._meta_run, self._input_lut)

    def run(self, tensor: NDArray[np.float32]) -> dict[str, NDArray[np.float32]]:
        """(1, 3, h, w) input tensor -> the graph's outputs by name (fresh arrays: ``decode``
        normalises the ``id`` map in place)."""
        values = self.session.run(self.output_names, {"images": tensor})
        return dict(zip(self.output_names, values))

    def _check_outputs(self, channels: dict[str, int | str | None]) -> None:
        try:
            self._check_channels(self.meta, channels)
        except AmotError as exc:
            raise AmotError(f"{self.path}: {exc}") from None

    def decode(self, outputs: dict[str, NDArray[np.float32]], lb: Letterbox,
               image_hw: tuple[int, int]) -> tuple[Detections, ReidFrame | None]:
        if self._check_channels is not None and self._channels_unchecked:
            self._check_outputs({name: out.shape[1] for name, out in outputs.items()})
            self._channels_unchecked = False
        return self.head.decode(outputs, self._meta_run, lb, image_hw, self.min_score, self.top_k,
                                self.class_mask)

    def detect(self, image_bgr: NDArray[np.uint8]) -> tuple[Detections, ReidFrame | None]:
        """One frame (H, W, 3) BGR uint8 (as OpenCV reads it) -> (detections in image pixels,
        the frame's ReID map for ``Tracker.update``, None for a model without one)."""
        tensor, lb = self.preprocess(image_bgr)
        return self.decode(self.run(tensor), lb, image_bgr.shape[:2])


Detector = OnnxDetector


def check_frame(image_bgr: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A frame as the detector takes it, else a ``ValueError`` naming what is wrong."""
    if not isinstance(image_bgr, np.ndarray):
        raise ValueError(f"frame_bgr: expected a NumPy array (H, W, 3) uint8, got {type(image_bgr).__name__}")
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.shape[0] < 1 or image_bgr.shape[1] < 1:
        raise ValueError(f"frame_bgr: expected shape (H, W, 3) (BGR, as cv2.imread gives), got "
                         f"{tuple(image_bgr.shape)}")
    if image_bgr.dtype != np.uint8:
        raise ValueError(f"frame_bgr: expected dtype uint8 (0-255 pixels), got {image_bgr.dtype}")
    return image_bgr
