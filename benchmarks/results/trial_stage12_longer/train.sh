#!/bin/bash
# stage 11 trained longer: stage 11's recipe from its fp32 weights (uncalibrated, runs/new23 =
# `python -m export.make_default --checkpoint runs/c23/best.pt --out-dir runs/new23`), lower lr
source /work/venv/bin/activate
cd /work/main
amot train --out runs/c24 --init runs/new23/amot-synth-s.onnx --arch jde-small-hcf --steps 3000 --batch 4 --lr 1.5e-4 \
    --crop 576x320 --val runs/val-synth2 --val-every 400 --val-frames 40 --vehicle-share van=0.28,truck=0.17,bus=0.25 \
    --synth-presets uav=0.45,hard=0.45,easy=0.1 --class-weight truck=1.5,bus=2.5 --other-class-weight 4 \
    --other-class-among car,van,truck,bus --box-iou-weight 1 --time-limit-min 85 --workers 1 --threads 2 \
    --ckpt-every 100 --seed 24
