#!/usr/bin/env bash
# Reproduce the shipped weights (fsai_tools/data/weights): simulate five training runs and a
# held-out one (another track and seed), train YOLOv5n and RekTNet with the toolkit's own
# commands, evaluate on the held-out run, and write the weights (fp16) and their card.
# On a 2-core CPU with AMX (bf16) this takes about 75 minutes (the two trainings in parallel).
set -euo pipefail
cd "$(dirname "$0")/.."
F=.venv/bin/fsai
W=${1:-work/train}
mkdir -p "$W"
sim() { $F simulate --track "$1" --seed "$2" ${3:+--duration $3} --out "$W/bags/$4" --quiet --force ${5:-}; }
sim FSDS_Training 1 60 fsds1 &
sim peanut 2 50 peanut2 &
wait
sim random:3 3 40 r3 --motion-blur &
sim random:4 4 40 r4 &
wait
sim random:5 5 30 r5 &
sim small_track 11 "" heldout &
wait
for b in fsds1 peanut2 r3 r4 r5 heldout; do
  $F ingest "$W/bags/$b" --out "$W/data/$b" --force --quiet
done
D=$W/data
TRAIN="$D/fsds1 $D/peanut2 $D/r3 $D/r4 $D/r5"
OMP_NUM_THREADS=1 $F train yolo $TRAIN --out "$W/yolo" --model n --epochs 18 --imgsz 1280 \
  --crop 640 --batch 16 --optimizer adam --lr0 0.002 --precision bf16 --val-max 60 --balance --seed 0 \
  --force > "$W/yolo.log" 2>&1 &
OMP_NUM_THREADS=1 $F train rektnet $TRAIN --out "$W/rektnet" --epochs 14 --crops-per-epoch 4000 \
  --batch 32 --lr 2e-3 --precision bf16 --seed 0 --force > "$W/rektnet.log" 2>&1 &
wait
.venv/bin/python scripts/ship_weights.py "$W"
