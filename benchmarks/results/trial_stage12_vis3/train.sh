#!/bin/bash
# stage 11 fine-tuned on renderer version 3's ground truth (the visibility counts the vehicles
# drawn over a vehicle, so the painted-over ones are ignored, not positives): the recipe and seed
# of trial_stage12_longer/train.sh, which trained on version 2's; only the labels (and the
# validation set's flags: runs/val-synth3, the same seeds as val-synth2) differ, and it stops after
# 55 min instead of 85.
#   amot synth runs/val-synth3 --preset uav --seed 4000 --num-seqs 2 --frames 40
#   amot synth runs/val-synth3 --preset hard --seed 4100 --num-seqs 2 --frames 40
source /work/venv/bin/activate
cd /work/main
amot train --out runs/c25 --init runs/new23/amot-synth-s.onnx --arch jde-small-hcf --steps 3000 --batch 4 --lr 1.5e-4 \
    --crop 576x320 --val runs/val-synth3 --val-every 400 --val-frames 40 --vehicle-share van=0.28,truck=0.17,bus=0.25 \
    --synth-presets uav=0.45,hard=0.45,easy=0.1 --class-weight truck=1.5,bus=2.5 --other-class-weight 4 \
    --other-class-among car,van,truck,bus --box-iou-weight 1 --time-limit-min 55 --workers 1 --threads 2 \
    --ckpt-every 100 --seed 24
