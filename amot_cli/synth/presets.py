"""Knobs of the synthetic UAV scene generator, and the named presets.

Units: world distances in metres, image distances in pixels, times in frames at the
sequence's fps unless a name says ``_per_s``. One preset is one :class:`SceneConfig`.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

from amot_cli.errors import AmotError


@dataclass(frozen=True)
class SceneConfig:
    """What makes a scene easy or hard. Every field has a physical unit in its name or doc."""

    px_per_m: float = 14.0            # ground resolution of the world texture at zoom 1
    world_scale: float = 2.6          # world size as a multiple of the frame size
    num_vehicles: int = 80            # moving cars, vans, trucks and buses
    num_pedestrians: int = 70
    vehicle_speed_m_s: tuple[float, float] = (4.0, 13.0)
    pedestrian_speed_m_s: tuple[float, float] = (0.8, 1.8)
    stop_prob_per_s: float = 0.05     # chance a moving vehicle starts a stop, per second
    stop_duration_s: tuple[float, float] = (1.0, 4.0)
    turn_prob: float = 0.5            # chance of turning at an intersection
    num_body_colours: int = 5         # fewer colours = more look-alike identities
    marking_prob: float = 0.7         # chance an object carries a small distinguishing marking
    pan_speed_px: float = 2.0         # camera pan speed, image pixels per frame
    rotation_deg_per_s: float = 2.0   # max camera rotation rate
    zoom_range: tuple[float, float] = (0.85, 1.25)  # altitude change as image zoom
    zoom_period_s: float = 20.0
    jump_prob_per_s: float = 0.1      # sudden camera jumps (large inter-frame displacement)
    jump_px: tuple[float, float] = (30.0, 80.0)
    num_trees: int = 30               # occluders hiding objects for several frames
    num_bridges: int = 1
    illumination_amp: float = 0.15    # relative brightness swing
    blur_prob: float = 0.1            # chance a frame is motion-blurred
    blur_px: tuple[int, int] = (3, 7)
    noise_std: float = 3.0            # Gaussian pixel noise (0..255 scale)
    jpeg_quality: tuple[int, int] = (70, 95)  # on-the-fly JPEG artefacts (render API only)
    num_ignore_regions: int = 0       # VisDrone-style ignored regions (parking lots)
    min_visibility: float = 0.25      # gt rows below this get conf flag 0 (not evaluated)
    # relative shares of car, van, truck, bus among new vehicles; None = the world's defaults
    # (0.62, 0.16, 0.11, 0.11). Training uses more vans; the presets keep the defaults.
    vehicle_shares: tuple[float, float, float, float] | None = None

    def with_overrides(self, **overrides: object) -> "SceneConfig":
        names = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise AmotError(f"unknown scene option(s): {', '.join(unknown)}")
        return replace(self, **overrides)  # type: ignore[arg-type]


PRESETS: dict[str, SceneConfig] = {
    "easy": SceneConfig(
        num_vehicles=40, num_pedestrians=25, stop_prob_per_s=0.02, num_body_colours=9,
        marking_prob=1.0, pan_speed_px=1.0, rotation_deg_per_s=0.0, zoom_range=(1.0, 1.1),
        jump_prob_per_s=0.0, num_trees=10, num_bridges=0, illumination_amp=0.05,
        blur_prob=0.0, noise_std=1.0, jpeg_quality=(90, 95),
    ),
    "uav": SceneConfig(),
    "hard": SceneConfig(
        num_vehicles=150, num_pedestrians=130, vehicle_speed_m_s=(5.0, 18.0), stop_prob_per_s=0.1,
        turn_prob=0.6, num_body_colours=2, marking_prob=0.5, pan_speed_px=4.0,
        rotation_deg_per_s=5.0, zoom_range=(0.7, 1.3), zoom_period_s=10.0,
        jump_prob_per_s=0.4, jump_px=(50.0, 140.0), num_trees=55, num_bridges=2,
        illumination_amp=0.3, blur_prob=0.3, blur_px=(5, 11), noise_std=6.0,
        jpeg_quality=(45, 80), num_ignore_regions=2,
    ),
}


def get_preset(name: str) -> SceneConfig:
    """The preset called ``name`` (easy, uav, hard); unknown names raise a one-line error."""
    try:
        return PRESETS[name]
    except KeyError:
        raise AmotError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})") from None
