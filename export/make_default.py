"""Export the trained default model to ``models/``: fp32 ONNX + its static int8 twin.

    python -m export.make_default --checkpoint runs/synth-s/best.pt --out-dir models

Calibration frames come from ``amot synth`` scenes with seeds disjoint from the validation
benchmark's (``--calib-seed``, default 7; the benchmark uses 1000+). ``--calibrate-hm`` then fits
per-class ``hm`` logit offsets on the int8 file and writes them into both
(``export.calibrate_hm`` with its defaults: seeds 500 / 600, also disjoint).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from amot_cli.detect.model_meta import ModelMeta
from amot_cli.sizes import parse_wh
from export.arch import recorded_input_hw
from export.jde_small import DEFAULT_CLASSES, build, count_parameters
from export.onnx_export import export_onnx
from export.quantize import quantize_int8, synth_calibration_frames

NAME = "amot-synth-s"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--out-dir", type=Path, default=Path("models"))
    ap.add_argument("--input", default=None,
                    help="default letterbox size WIDTHxHEIGHT (default: the checkpoint's training input)")
    ap.add_argument("--calib-seed", type=int, default=7)
    ap.add_argument("--calib-frames", type=int, default=48)
    ap.add_argument("--calibrate-hm", action="store_true",
                    help="then fit per-class hm logit offsets for the tracker's 0.4 (export.calibrate_hm)")
    args = ap.parse_args(argv)

    ck = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    classes = tuple(ck.get("classes", DEFAULT_CLASSES))
    model = build(ck.get("arch", "jde-small"), len(classes))
    model.load_state_dict(ck["model"])
    model.eval()
    if args.input is None:
        h, w = recorded_input_hw(ck) or (384, 672)  # the size it was trained at
    else:
        w, h = parse_wh(args.input, "--input", multiple_of=32)
    init = ck.get("config", {}).get("init", "none")
    how = ("trained from scratch" if init == "none" else
           "fine-tuned from the previous amot-synth-s" if init == "synth" else f"fine-tuned from {init}")
    source = (f"{NAME}: JDESmall ({count_parameters(model)} params) {how} on amot synth scenes by amot train "
              f"(pair losses), step {ck['step']}")
    meta = ModelMeta(input_hw=(h, w), classes=classes, stride=4, wh_format="wh", source=source)
    fp32 = args.out_dir / f"{NAME}.onnx"
    report = export_onnx(model, fp32, meta)
    print(report.summary())
    frames = synth_calibration_frames(args.calib_seed, args.calib_frames)
    q = quantize_int8(fp32, args.out_dir / f"{NAME}-int8.onnx", frames)
    print(q.summary())
    if args.calibrate_hm:
        from export.calibrate_hm import calibrate

        print("\n".join(calibrate(q.path, [fp32])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
