#!/bin/bash
# Trial: stage 12 (bundled; ../trial_stage12_ped_v7/) fine-tuned again on renderer version 7,
# with more `hard` scenes and a heavier pedestrian heatmap. Stage 12 meets the pedestrian AP50
# target (0.95) on 9 of 12 `hard` seed sets (below: 11000 0.945, 12000 0.943, 14000 0.911;
# ../stage12/seeds/table.md); every other target of issue 10 is met. Differences from
# ../trial_stage12_ped_v7/train.sh: init = stage 12, presets hard 0.65 / uav 0.3 / easy 0.05
# (was 0.55 / 0.35 / 0.1), pedestrian weight 2.5 (was 2), seed 29. Same validation set.
set -e
source /work/venv/bin/activate
cd /work/main
[ -d runs/val-synth7 ] || { amot synth runs/val-synth7 --preset uav --seed 4000 --num-seqs 2 --frames 40;
                            amot synth runs/val-synth7 --preset hard --seed 4100 --num-seqs 2 --frames 40; }
amot train --out runs/c29 --init models/amot-synth-s.onnx --arch jde-small-hcf --steps 3000 --batch 4 --lr 1.5e-4 \
    --crop 576x320 --val runs/val-synth7 --val-every 300 --val-frames 40 --vehicle-share van=0.28,truck=0.17,bus=0.25 \
    --synth-presets uav=0.3,hard=0.65,easy=0.05 --class-weight pedestrian=2.5,truck=1.5,bus=2.5 --other-class-weight 4 \
    --other-class-among car,van,truck,bus --box-iou-weight 1 --time-limit-min ${MINUTES:-65} --workers 1 --threads 2 \
    --ckpt-every 100 --seed 29
