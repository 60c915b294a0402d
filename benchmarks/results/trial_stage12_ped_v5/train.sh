#!/bin/bash
# Trial: stage 11 (the bundled fp32 file, offsets and fused heads as shipped) fine-tuned on
# renderer version 5's scenes with the pedestrian heatmap weighted x2 and more `hard` pairs, to
# see whether hard's small, partly hidden pedestrians (../camera_v5/ped_misses.md) can be found
# without losing the vehicles. Stage 11's recipe otherwise (../trial_stage12_vis3/train.sh).
#   amot synth runs/val-synth5 --preset uav --seed 4000 --num-seqs 2 --frames 40
#   amot synth runs/val-synth5 --preset hard --seed 4100 --num-seqs 2 --frames 40
set -e
source /work/venv/bin/activate
cd /work/main
[ -d runs/val-synth5 ] || { amot synth runs/val-synth5 --preset uav --seed 4000 --num-seqs 2 --frames 40;
                            amot synth runs/val-synth5 --preset hard --seed 4100 --num-seqs 2 --frames 40; }
amot train --out runs/c26 --init models/amot-synth-s.onnx --arch jde-small-hcf --steps 3000 --batch 4 --lr 1.5e-4 \
    --crop 576x320 --val runs/val-synth5 --val-every 300 --val-frames 40 --vehicle-share van=0.28,truck=0.17,bus=0.25 \
    --synth-presets uav=0.35,hard=0.55,easy=0.1 --class-weight pedestrian=2,truck=1.5,bus=2.5 --other-class-weight 4 \
    --other-class-among car,van,truck,bus --box-iou-weight 1 --time-limit-min 55 --workers 1 --threads 2 \
    --ckpt-every 100 --seed 26
