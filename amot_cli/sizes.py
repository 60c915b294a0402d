"""Image sizes on the command line: one convention everywhere, WIDTHxHEIGHT (as 1280x720).

``amot synth --size``, ``amot track --input-size`` and the benchmarks' size options all read
WIDTHxHEIGHT; the contract's ``amot.input_size`` metadata key stays H x W (a file format,
fixed by SPEC) and ``amot info`` shows both.
"""
from __future__ import annotations

from amot_cli.errors import AmotError


def parse_wh(text: str, option: str, multiple_of: int = 1, minimum: int = 1,
             landscape: bool = False) -> tuple[int, int]:
    """'1280x720' -> (1280, 720) = (width, height) in pixels; one-line ``AmotError`` otherwise.
    ``landscape``: a portrait size is refused as the HEIGHTxWIDTH mistake, with the hint."""
    try:
        w, h = (int(v) for v in str(text).lower().replace(" ", "").replace("×", "x").split("x"))
    except ValueError:
        raise AmotError(f"{option} {text!r}: expected WIDTHxHEIGHT in pixels, such as 1280x720") from None
    if w < minimum or h < minimum:
        raise AmotError(f"{option} {text}: width and height must be at least {minimum}")
    if w % multiple_of or h % multiple_of:
        raise AmotError(f"{option} {text}: width and height must be multiples of {multiple_of}")
    if landscape and h > w:
        raise AmotError(f"{option} {text}: sizes are WIDTHxHEIGHT, so this is {w} wide and {h} high "
                        f"(portrait); did you mean {h}x{w}?")
    return w, h


def format_wh(hw: tuple[int, int]) -> str:
    """(H, W) -> 'WxH', the way sizes are written everywhere for people."""
    return f"{hw[1]}x{hw[0]}"
