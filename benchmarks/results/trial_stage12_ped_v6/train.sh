#!/bin/bash
# Trial: the bundled fp32 file (stage 11 at 736x416, offsets and fused heads as shipped)
# fine-tuned on renderer version 6's scenes, where a pedestrian's visibility follows its drawn
# figure: figures a canopy paints over are no longer positives, heads and torsos above one are no
# longer ignored. The recipe of ../trial_stage12_ped_v5/train.sh (pedestrian heatmap x2, more
# `hard` pairs), with the letterbox at the bundled input (736x416, the --init model's) and
# validation on version 6's scenes of the same seeds.
set -e
source /work/venv/bin/activate
cd /work/main
[ -d runs/val-synth6 ] || { amot synth runs/val-synth6 --preset uav --seed 4000 --num-seqs 2 --frames 40;
                            amot synth runs/val-synth6 --preset hard --seed 4100 --num-seqs 2 --frames 40; }
amot train --out runs/c27 --init models/amot-synth-s.onnx --arch jde-small-hcf --steps 3000 --batch 4 --lr 1.5e-4 \
    --crop 576x320 --val runs/val-synth6 --val-every 300 --val-frames 40 --vehicle-share van=0.28,truck=0.17,bus=0.25 \
    --synth-presets uav=0.35,hard=0.55,easy=0.1 --class-weight pedestrian=2,truck=1.5,bus=2.5 --other-class-weight 4 \
    --other-class-among car,van,truck,bus --box-iou-weight 1 --time-limit-min 55 --workers 1 --threads 2 \
    --ckpt-every 100 --seed 27
