"""Image sizes on the command line: one convention everywhere, WIDTHxHEIGHT (as 1280x720).

``amot synth --size``, ``amot track --input-size`` and the benchmarks' size options all read
WIDTHxHEIGHT; the contract's ``amot.input_size`` metadata key stays H x W (a file format,
fixed by SPEC) and ``amot info`` shows both.
"""
from __future__ import annotations

from amot_cli.errors import AmotError


def parse_wh(text: str, option: str, multiple_of: int = 1, minimum: int = 1) -> tuple[int, int]:
    """'1280x720' -> (1280, 720) = (width, height) in pixels; one-line ``AmotError`` otherwise."""
    try:
        w, h = (int(v) for v in str(text).lower().replace(" ", "").split("x"))
    except ValueError:
        raise AmotError(f"{option} {text!r}: expected WIDTHxHEIGHT in pixels, such as 1280x720") from None
    if w < minimum or h < minimum:
        raise AmotError(f"{option} {text}: width and height must be at least {minimum}")
    if w % multiple_of or h % multiple_of:
        raise AmotError(f"{option} {text}: width and height must be multiples of {multiple_of}")
    return w, h


def format_wh(hw: tuple[int, int]) -> str:
    """(H, W) -> 'WxH', the way sizes are written everywhere for people."""
    return f"{hw[1]}x{hw[0]}"
