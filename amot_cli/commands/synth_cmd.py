"""``amot synth``: render synthetic UAV sequences with ground truth (MOTChallenge, VisDrone-MOT
or UAVDT layout)."""
from __future__ import annotations

import time

import click

from amot_cli.sizes import parse_wh
from amot_cli.synth.presets import PRESETS


def parse_size(text: str) -> tuple[int, int]:
    """``--size WIDTHxHEIGHT`` '1280x720' -> (1280, 720), even and >= 64; portrait sizes are
    refused as the HEIGHTxWIDTH mistake (the scenes are landscape drone views)."""
    return parse_wh(text, "--size", multiple_of=2, minimum=64, landscape=True)


@click.command("synth")
@click.argument("out_dir", type=click.Path(file_okay=False))
@click.option("--num-seqs", type=click.IntRange(1), default=1, show_default=True)
@click.option("--frames", type=click.IntRange(1), default=150, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--size", default="1280x720", show_default=True, help="WIDTHxHEIGHT in pixels.")
@click.option("--fps", type=click.FloatRange(1, 240), default=30.0, show_default=True)
@click.option("--preset", type=click.Choice(sorted(PRESETS)), default="uav", show_default=True)
@click.option("--layout", type=click.Choice(["mot", "visdrone", "uavdt"]), default="mot", show_default=True,
              help="Folder layout and annotation format of the data set to imitate.")
@click.option("--video/--no-video", default=False, help="Also write OUT_DIR/<seq>.mp4 (H.264).")
@click.option("--overwrite", is_flag=True, help="Replace existing sequences of the same name.")
@click.option("--quiet", is_flag=True)
def synth(out_dir: str, num_seqs: int, frames: int, seed: int, size: str, fps: float, preset: str,
          layout: str, video: bool, overwrite: bool, quiet: bool) -> None:
    """Render synthetic UAV sequences with ground truth into OUT_DIR.

    mot: OUT_DIR/<seq>/img1/*.jpg + gt/gt.txt + seqinfo.ini; visdrone: OUT_DIR/sequences/<seq>/
    + annotations/<seq>.txt; uavdt: OUT_DIR/UAV-benchmark-M/<seq>/ + GT/<seq>_gt_whole.txt and
    _gt_ignore.txt. The same seed gives identical output.
    """
    from amot_cli.synth.writer import write_sequences

    wh = parse_size(size)
    t0 = time.perf_counter()
    written = write_sequences(out_dir, num_seqs, frames, seed, preset, wh, fps, video, overwrite,
                              layout)
    dt = time.perf_counter() - t0
    if not quiet:
        for seq in written:
            click.echo(f"{seq.path}  {seq.frames} frames, {seq.objects} identities"
                       + (f", video {seq.video}" if seq.video else ""))
        total = sum(s.frames for s in written)
        click.echo(f"{total} frames in {dt:.1f} s ({total / max(dt, 1e-9):.1f} frames/s)")
