#!/usr/bin/env bash
# Reproduce the shipped weights (fsai_tools/data/weights).
#
#   bash scripts/train_weights.sh [WORK] [sim|fs]
#
# sim (default): simulate five training runs and a held-out one (another track and seed), train
#   yolov5n-sim and rektnet-sim with the toolkit's own commands, evaluate on the held-out run,
#   and write the weights (fp16) and their card. About 75 minutes on a 2-core CPU with AMX.
# fs: yolov5n-fs, fine-tuned from the shipped yolov5n-sim on the real frames of
#   ../shared/data/real-cones (CC BY 4.0, BGRacing; one dataset per video, the autox3 video held
#   out) mixed with simulated runs, validated on other videos and another run than it trains on;
#   then a second stage with runs that see large orange cones from afar (FROM_STAGE=2 runs only it).
# FSAI overrides the command (default .venv/bin/fsai); REAL the real-cones folder.
set -euo pipefail
cd "$(dirname "$0")/.."
F=${FSAI:-.venv/bin/fsai}
W=${1:-work/train}
WHAT=${2:-sim}
mkdir -p "$W"
sim() { $F simulate --track "$1" --seed "$2" ${3:+--duration $3} --out "$W/bags/$4" --quiet --force ${5:-}; }

if [ "$WHAT" = fs ] && [ "${FROM:-data}" = data ]; then
  # one dataset per video of the real set (links to the shared frames)
  R=$(cd "${REAL:-../shared/data/real-cones}" && pwd)
  for v in autox autox2 autox3 autox4 accel single; do
    d="$W/real/$v"
    rm -rf "$d"
    mkdir -p "$d/images" "$d/labels"
    cp "$R/data.yaml" "$d/"
    for img in "$R"/images/*.jpg; do
      n=$(basename "$img")
      if [ "$v" = single ]; then [[ $n == autox_[0-9]_jpg* ]] || continue
      else [[ $n == "${v}"_mp4-* ]] || continue; fi
      ln -s "$img" "$d/images/$n"
      ln -s "$R/labels/${n%.jpg}.txt" "$d/labels/${n%.jpg}.txt"
    done
    $F ingest "$d" --out "$W/data/real-$v" --force --quiet
  done
  sim FSDS_Training 1 40 fsds1 &
  sim random:3 3 30 r3 --motion-blur &
  wait
  sim random:4 4 30 r4 &
  sim random:21 21 15 simval &
  wait
  sim small_track 11 "" heldout
  # stage 2's runs: tracks with large orange cones seen from afar (start and finish gates)
  sim peanut 2 60 peanut2 &
  sim acceleration 5 "" accel5 &
  wait
  sim skidpad 6 "" skid6 &
  # two runs no decision looks at, scored by ship_weights.py only (FRESH_RUNS there)
  sim small_track 12 "" fresh-small_track-s12 &
  wait
  sim random:91 91 25 fresh-random91-s91
  for b in fsds1 r3 r4 simval heldout peanut2 accel5 skid6 fresh-small_track-s12 \
           fresh-random91-s91; do
    $F ingest "$W/bags/$b" --out "$W/data/$b" --force --quiet
  done
  if [ "${STOP_AFTER_DATA:-0}" = 1 ]; then exit 0; fi
fi
if [ "$WHAT" = fs ]; then
  D=$W/data
  # train on whole videos and runs, validate on other videos and another run; the autox3 video
  # and small_track seed 11 are never seen. Weights: real frames 60 %, simulated 40 %, each
  # dataset by its frame count (autox 219, autox4 45, single 3; fsds1 399, r3 299, r4 299).
  VAL="--val $D/real-autox2 --val $D/real-accel --val $D/simval"
  if [ "${FROM_STAGE:-1}" = 1 ]; then
  OMP_NUM_THREADS=1 nice -n 5 $F train yolo "$D/real-autox" "$D/real-autox4" "$D/real-single" \
    "$D/fsds1" "$D/r3" "$D/r4" $VAL \
    --sample-weights 49,10,1,16,12,12 --epoch-frames 240 --val-max 20 --keep-scale \
    --weights yolov5n-sim --model n --epochs 22 --imgsz 1280 --crop 640 --batch 16 \
    --optimizer adam --lr0 0.0015 --precision bf16 --balance --seed 0 \
    --out "$W/yolo-fs" --force > "$W/yolo-fs.log" 2>&1
  fi
  # stage 2: stage 1 had 36 large orange cones, all near (median box 132 px high); the held-out
  # run's are far (median 21 px) and it found 43 % of them. Eight epochs more with three runs
  # that see large orange cones from afar (peanut, acceleration, skidpad: 937 of them), real
  # frames 55 %, simulated 45 %.
  OMP_NUM_THREADS=1 nice -n 5 $F train yolo "$D/real-autox" "$D/real-autox4" "$D/real-single" \
    "$D/fsds1" "$D/r3" "$D/r4" "$D/peanut2" "$D/accel5" "$D/skid6" $VAL \
    --sample-weights 45,9,1,9,6,6,8,7,9 --epoch-frames 240 --val-max 20 --keep-scale \
    --weights "$W/yolo-fs/best.pt" --model n --epochs 8 --imgsz 1280 --crop 640 --batch 16 \
    --optimizer adam --lr0 0.0008 --precision bf16 --balance --seed 1 \
    --out "$W/yolo-fs-stage2" --force > "$W/yolo-fs-stage2.log" 2>&1
  ${PYTHON:-.venv/bin/python} scripts/ship_weights.py "$W" fs
  exit 0
fi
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
