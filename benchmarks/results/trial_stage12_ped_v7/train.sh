#!/bin/bash
# Trial: the bundled fp32 file (stage 11 at 736x416, offsets and fused heads as shipped)
# fine-tuned on renderer version 7's scenes, where pedestrians and vehicles heed each other:
# pedestrians wait at kerbs beside traffic, no pedestrian stands on a vehicle. On version 7 the
# bundled file meets the pedestrian target on 5 of 12 `hard` seed sets (version 6: 11 of 12,
# ../render_v7/seeds/). The recipe of ../trial_stage12_ped_v6/train.sh, validated on version 7's
# scenes of the same seeds (runs/val-synth7).
set -e
source /work/venv/bin/activate
cd /work/main
[ -d runs/val-synth7 ] || { amot synth runs/val-synth7 --preset uav --seed 4000 --num-seqs 2 --frames 40;
                            amot synth runs/val-synth7 --preset hard --seed 4100 --num-seqs 2 --frames 40; }
amot train --out runs/c28 --init models/amot-synth-s.onnx --arch jde-small-hcf --steps 3000 --batch 4 --lr 1.5e-4 \
    --crop 576x320 --val runs/val-synth7 --val-every 300 --val-frames 40 --vehicle-share van=0.28,truck=0.17,bus=0.25 \
    --synth-presets uav=0.35,hard=0.55,easy=0.1 --class-weight pedestrian=2,truck=1.5,bus=2.5 --other-class-weight 4 \
    --other-class-among car,van,truck,bus --box-iou-weight 1 --time-limit-min ${MINUTES:-65} --workers 1 --threads 2 \
    --ckpt-every 100 --seed 28
