"""Every threshold of the AMOT tracker in one typed dataclass, with presets and YAML loading.

The defaults are the paper's / the authors' release's (SPEC §2-5). The ablation switches
(``amc``, ``amc_direction``, ``cost_form``, ``sigma``, ``mtc``, ``mtc_lambda_px``,
``mtc_overlap_iou``) are parameters of one association mechanism, not separate trackers.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from amot_cli.errors import ConfigError

#: VisDrone category ids (SPEC "Outputs") used by the per-class low-score overrides.
VAN, TRUCK, BUS = 5, 6, 9

AmcDirection = Literal["both", "forward", "backward"]
OutputBox = Literal["detection", "kalman"]


_BASELINE: dict[str, Any] = {"amc": False, "mtc": False, "motion_gate": True}
#: preset name -> the fields it sets on top of the defaults (``TrackerConfig.preset``).
PRESETS: dict[str, dict[str, Any]] = {
    "amot": {},
    "baseline": _BASELINE,
    "fairmot": {**_BASELINE, "stage1_thresh": 0.4, "stage2_thresh": 0.5,
                "unconfirmed_thresh": 0.7, "byte_low_stage": False, "stage2_lost": False,
                "iou_plus_one": True, "output_box": "kalman"},
}


def _default_low_by_class() -> dict[int, float | None]:
    # Released code: low stage > 0.1 for truck and bus, disabled (None) for van.
    return {TRUCK: 0.1, BUS: 0.1, VAN: None}


@dataclass
class TrackerConfig:
    """All tracker thresholds. Scores are detector confidences in [0, 1]; costs in [0, 1].

    Detection split: high = ``score > high_thresh``; low = ``low < score <= high_thresh`` with
    ``low`` = ``low_thresh_by_class.get(class, low_thresh)``; ``None`` disables the low stage
    for that class. New tracks need ``score >= new_track_thresh``.

    Stage 1 (``stage1_thresh``): confirmed Tracked+Lost tracks vs high dets by
    C_uni (form ``cost_form``) when ``amc`` is on. With ``amc`` off (or no ReID map) the
    stage-1 cost is C_App = max(0, 1 - cos(smoothed track embedding, det embedding)) -- form 1
    with C_AMC = 0, the paper's baseline -- for every ``cost_form``. ``motion_gate`` passes the
    stage-1 cost through FairMOT's Kalman gate (``costs.fuse_motion``); on in the baseline.
    Stage 2 (``stage2_thresh``): unmatched tracks vs remaining high dets by 1 - IoU.
    Stage 3 (``stage3_thresh``): remaining Tracked tracks vs low dets by 1 - IoU.
    Unconfirmed (``unconfirmed_thresh``): (1 - IoU) * C_AMC (1 - IoU with AMC off).
    Duplicates: Tracked/Lost pairs with 1 - IoU < ``duplicate_thresh``: the one whose
    last update came longer after its start (``frame_id - start_frame``, FairMOT/ByteTrack)
    stays; on a tie the Tracked one goes.
    ``track_buffer`` frames at 30 fps, scaled by fps/30 (``max_time_lost``): a Lost track last
    updated on frame f can still be re-found on frame f + max_time_lost + 2 and is removed
    after that frame's association if it was not. That is what FairMOT/ByteTrack do: they
    expire after association, and their list bookkeeping keeps a track marked removed in
    the Lost pool for one more frame (a track re-found on that frame is dropped the next
    time it is lost; ``Tracker._expire``).
    Unconfirmed tracks get no Kalman predict (FairMOT/ByteTrack predict only the
    confirmed Tracked and Lost tracks); their IoU uses the last corrected box.
    MTC (SPEC §5): ``mtc_lambda_px`` image pixels between the ReID peak and the Kalman centre,
    ``mtc_overlap_iou`` (IoU with any current detection at or above it vetoes the
    continuation), ``mtc_min_history`` entries in a FIFO state buffer of ``mtc_buffer_size``
    frames whose last ``mtc_consecutive`` are consecutive frames.

    Output boxes (``output_box``): ``"detection"`` -- a matched track outputs the box of the
    detection it was matched to on this frame, an MTC-continued one its Kalman prediction:
    what the released AMOT code writes (``track.curr_tlwh``); ``"kalman"`` -- the Kalman
    state after the correction, as FairMOT and ByteTrack write (``track.tlwh``). Kalman boxes
    lag behind camera jumps and keep the aspect ratio a track was started with for dozens
    of frames (its process noise is 1e-2 / 1e-5), which costs false positives wherever a
    tracker keeps a track the box of which the Kalman filter cannot follow
    (benchmarks/fp_sources.py).

    Where the AMOT runtime deliberately differs from FairMOT's ``JDETracker.update`` (each
    switch below gives FairMOT's behaviour when set as in ``preset("fairmot")``):

    * ``byte_low_stage`` (True): BYTE's stage 3, Tracked tracks vs low detections. FairMOT
      drops every detection at or below ``high_thresh`` before association (False).
    * ``stage2_lost`` (True): Lost tracks take part in the IoU stage 2 (SPEC §4, the released
      AMOT code). FairMOT and ByteTrack put only Tracked tracks there (False).
    * ``per_class`` (True): association, duplicate removal and new tracks run per class,
      as the released AMOT code does for VisDrone. FairMOT's tracker is class-agnostic
      (False: one pool; a track keeps the class of the detection that started it).
      IDs are unique across classes either way (one counter per tracker): the released AMOT
      code numbers IDs per class (SPEC §6 rejects that); FairMOT's counter is global.
    * ``iou_plus_one`` (False): IoU of boxes as continuous px. FairMOT/ByteTrack (and the
      released AMOT code) compute IoU with ``cython_bbox``, which counts w = x2 - x1 + 1 and
      h = y2 - y1 + 1 (True); used in stages 2/3, unconfirmed and duplicates, not in MTC.
    * ``output_box`` (``"detection"``, above): FairMOT outputs Kalman boxes (``"kalman"``).
    * thresholds: FairMOT's stage 1 is 0.4 (``stage1_thresh``), its IoU stage 0.5
      (``stage2_thresh``), its unconfirmed stage 1 - IoU with limit 0.7
      (``unconfirmed_thresh``); the paper / released AMOT code use 0.6 / 0.8 / 0.5.

    ``appearance`` False (a detector without an ``id`` map, :meth:`motion_only`): stage 1 is
    1 - IoU like stages 2/3 (motion gate as configured); needs ``amc`` and ``mtc`` off.
    """

    high_thresh: float = 0.4
    new_track_thresh: float = 0.4
    low_thresh: float = 0.2
    low_thresh_by_class: dict[int, float | None] = field(default_factory=_default_low_by_class)
    stage1_thresh: float = 0.6
    stage2_thresh: float = 0.8
    stage3_thresh: float = 0.2
    unconfirmed_thresh: float = 0.5
    duplicate_thresh: float = 0.15
    track_buffer: int = 30
    ema_alpha: float = 0.9
    amc: bool = True
    amc_direction: AmcDirection = "both"
    cost_form: int = 1
    sigma: float = 5.0
    motion_gate: bool = False
    mtc: bool = True
    mtc_lambda_px: float = 3.0
    mtc_overlap_iou: float = 0.2
    mtc_min_history: int = 10
    mtc_consecutive: int = 3
    mtc_buffer_size: int = 20
    byte_low_stage: bool = True
    stage2_lost: bool = True
    per_class: bool = True
    iou_plus_one: bool = False
    output_box: OutputBox = "detection"
    appearance: bool = True

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ presets
    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "TrackerConfig":
        """``"amot"``: AMC (both directions, C_uni form 1) + MTC, no Kalman gate.

        ``"baseline"``: the paper's baseline row (FairMOT network + two-stage BYTE
        association): no AMC, no MTC; its stage-1 cost is exactly FairMOT's
        ``fuse_motion(C_App)``: C_App = max(0, 1 - cos(smoothed track emb, det emb)), set to
        +inf where the squared Mahalanobis distance of the det's xyah to the track's
        Kalman projection exceeds chi2_0.95(4 dof) = 9.4877, then 0.98 * C_App +
        0.02 * Mahalanobis^2; Hungarian with limit 0.6. Stages 2/3, unconfirmed and new-track
        rules are the same as AMOT's (the IoU-only forms).

        ``"fairmot"``: the baseline with every deliberate difference from FairMOT's
        ``JDETracker.update`` switched to FairMOT's rule (see the class docstring), run per
        class: stage 1 limit 0.4, no low-detection stage, stage 2 on Tracked tracks only with
        limit 0.5, unconfirmed limit 0.7, ``cython_bbox`` IoU. tests/fairmot_reference.py
        checks it ID for ID against a literal re-implementation of FairMOT's loop.
        """
        if name not in PRESETS:
            raise ConfigError(f"unknown tracker preset {name!r} (choose from {', '.join(PRESETS)})")
        return cls.from_dict({**PRESETS[name], **overrides})

    def motion_only(self) -> "TrackerConfig":
        """This config without anything that needs an appearance map: the appearance term,
        AMC and MTC off (for models without an ``id`` output)."""
        return dataclasses.replace(self, appearance=False, amc=False, mtc=False)

    # --------------------------------------------------------------- (de)serialise
    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["low_thresh_by_class"] = dict(self.low_thresh_by_class)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrackerConfig":
        """Build from a plain dict; ``preset: NAME`` starts from that preset."""
        if not isinstance(d, dict):
            raise ConfigError("tracker config must be a mapping of key: value")
        d = dict(d)
        base = cls()
        if "preset" in d:
            name = d.pop("preset")
            base = cls.preset(str(name))
        names = {f.name: f for f in dataclasses.fields(cls)}
        values = base.to_dict()
        for key, value in d.items():
            if key not in names:
                raise ConfigError(f"unknown tracker config key {key!r}")
            values[key] = _coerce(key, value, values[key])
        return cls(**values)

    @classmethod
    def from_yaml(cls, path: str | Path) -> "TrackerConfig":
        import yaml

        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot read tracker config {p}: {exc.strerror}") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            line = getattr(getattr(exc, "problem_mark", None), "line", None)
            where = f" line {line + 1}" if line is not None else ""
            raise ConfigError(f"tracker config {p}{where}: not valid YAML") from None
        return cls.from_dict(data or {})

    # ----------------------------------------------------------------- validate
    def validate(self) -> None:
        """Raise AmotError (one line, naming the key) on an out-of-range value."""
        unit = ["high_thresh", "new_track_thresh", "low_thresh", "stage1_thresh",
                "stage2_thresh", "stage3_thresh", "unconfirmed_thresh", "duplicate_thresh",
                "mtc_overlap_iou"]
        for key in unit:
            v = getattr(self, key)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"tracker config {key}={v} must be in [0, 1]")
        if not 0.0 <= self.ema_alpha < 1.0:
            raise ConfigError(f"tracker config ema_alpha={self.ema_alpha} must be in [0, 1)")
        if self.low_thresh > self.high_thresh:
            raise ConfigError("tracker config low_thresh must not exceed high_thresh")
        for c, v in self.low_thresh_by_class.items():
            if v is not None and not 0.0 <= v <= 1.0:
                raise ConfigError(f"tracker config low_thresh_by_class[{c}]={v} must be in [0, 1]")
        if self.amc_direction not in ("both", "forward", "backward"):
            raise ConfigError(f"tracker config amc_direction={self.amc_direction!r} must be "
                            "'both', 'forward' or 'backward'")
        if self.output_box not in ("detection", "kalman"):
            raise ConfigError(f"tracker config output_box={self.output_box!r} must be "
                            "'detection' or 'kalman'")
        if self.cost_form not in (1, 2, 3):
            raise ConfigError(f"tracker config cost_form={self.cost_form} must be 1, 2 or 3")
        for key in ("sigma", "mtc_lambda_px"):
            if getattr(self, key) <= 0:
                raise ConfigError(f"tracker config {key}={getattr(self, key)} must be > 0")
        for key in ("track_buffer", "mtc_min_history", "mtc_consecutive", "mtc_buffer_size"):
            if getattr(self, key) < 1:
                raise ConfigError(f"tracker config {key}={getattr(self, key)} must be >= 1")
        if not self.appearance and (self.amc or self.mtc):
            raise ConfigError("tracker config appearance=false needs amc=false and mtc=false "
                            "(both use the appearance map)")
        if self.mtc_buffer_size < max(self.mtc_min_history, self.mtc_consecutive):
            raise ConfigError("tracker config mtc_buffer_size must be >= mtc_min_history "
                            "and mtc_consecutive")

    def max_time_lost(self, frame_rate: float) -> int:
        """``int(frame_rate / 30 * track_buffer)`` (FairMOT/ByteTrack's ``max_time_lost``);
        a Lost track is re-findable up to max_time_lost + 2 frames after its last update."""
        return int(frame_rate / 30.0 * self.track_buffer)

    def low_thresh_for(self, cls_id: int) -> float | None:
        return self.low_thresh_by_class.get(int(cls_id), self.low_thresh)


def _coerce(key: str, value: Any, default: Any) -> Any:
    """Type-check ``value`` against the type of the field's default; one-line errors."""
    if key == "low_thresh_by_class":
        if not isinstance(value, dict):
            raise ConfigError(f"tracker config {key} must be a mapping of class id: score or null")
        out: dict[int, float | None] = {}
        for c, v in value.items():
            try:
                cid = int(c)
            except (TypeError, ValueError):
                raise ConfigError(f"tracker config {key} has a non-integer class id {c!r}") from None
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ConfigError(f"tracker config {key}[{c}] must be a number or null")
            out[cid] = None if v is None else float(v)
        return out
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"tracker config {key} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"tracker config {key} must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"tracker config {key} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"tracker config {key} must be a string, got {value!r}")
        return value
    return value
