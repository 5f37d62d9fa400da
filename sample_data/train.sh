#!/usr/bin/env bash
# Issue 8's training run of the shipped lite model, resumable and replayable: generate the wide-domain data set
# (same seed, same bytes), then train the lite model (GroupNorm heads) through the recorded schedule. A run split
# across working sessions may have its cosine length changed at epoch boundaries; each stage below resumes from
# runs/shipped/last.pt with the --epochs that was in force and stops where that stage stopped (--stop-after keeps
# the schedule of --epochs), so replaying the stages gives the same run, epoch for epoch (runs/shipped/results.csv's
# lr column). Fourth session: 28 epochs in one cosine, then 60 (to 36; the fifth session went on to 60, the
# best epoch then was 52), then 100 (fifth session to 73, sixth on to 100; the shipped model is its epoch 91). A stage already done (its epoch in
# last.pt) is skipped, so the script also continues a stopped run; then the semantic head (below). Run it in the
# background, niced, e.g.
#   nohup setsid nice -n 19 bash sample_data/train.sh > runs/train_job.log 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
export NUMBA_THREADING_LAYER=omp
SEMCLI=${SEMCLI:-.venv/bin/semcli}
PY=${PY:-.venv/bin/python}
RUN=runs/shipped
# the data sets hold each image's depth (depth/) since the thirteenth session; a folder made before lacks it and is
# rendered again (same seed, the same images and labels byte for byte, and the depth beside them), as is one whose
# rendering stopped (a split's annotation file is written after its last depth image)
rendered() {  # rendered DIR SPLIT: the split is complete, depth and the records' up vectors (sixteenth session) included
  [ -d "$1/depth/$2" ] && [ "$1/annotations/instances_$2.json" -nt "$1/depth/$2" ] &&
    grep -q '"pinhole"' "$1/annotations/instances_$2.json"
}
if ! rendered runs/wide3500 test; then
  "$SEMCLI" synth --dataset runs/wide3500 --seed 2 --split 3200,150,150
fi
done_epochs() {  # the last finished epoch in the run folder $RUN (0 when there is none)
  [ -f "$RUN/last.pt" ] || { echo 0; return; }
  "$PY" -c "import sys, torch; print(torch.load(sys.argv[1], map_location='cpu', weights_only=False)['epoch'])" "$RUN/last.pt"
}
# stage: the cosine length (--epochs) in force, and the epoch the stage ended after
STAGES="28:28 60:60 100:100"
for stage in $STAGES; do
  epochs=${stage%%:*} stop=${stage##*:}
  [ "$(done_epochs)" -ge "$stop" ] && continue
  if [ ! -f "$RUN/last.pt" ]; then
    "$SEMCLI" train --data runs/wide3500 --model-config yolact_res2net_lite --epochs "$epochs" --stop-after "$stop" \
      --max-iters 250 --batch-size 8 --optimizer adamw --lr 0.003 --warmup-iters 200 --schedule cosine --seed 0 \
      --threads 2 --out "$RUN"
  else
    "$SEMCLI" train --data runs/wide3500 --out "$RUN" --resume --epochs "$epochs" --stop-after "$stop"
  fi
done
# The dense semantic head, trained alone on the frozen best epoch above (10 epochs, one cosine, no augmentation: in
# the seventh session it beat the same run with augmentation on validation, 76.7 against 75.8%). Ninth session: its
# train split is wide3500's joined by the 1,600 training images of two basic-domain sets (the generator of `semcli
# synth` sessions, scenes drawn apart from any session's); validation stays wide3500's (runs/semantic_mixed2).
# Thirteenth session: the same run with the head also reading each image's depth (--depth-inputs), and with no
# instance masks painted over its labels (--paint-classes ""): the instance model's person masks covered plain
# staircases. Fourteenth session: the same step on a 16-epoch cosine (validation still rose at the 10-epoch run's
# end). Fifteenth session: the head's convs 128 channels wide instead of 64 (--semantic-channels 128; validation
# 92.95 against 92.30%). Its best validation epoch (pixel accuracy of the class image) is the shipped model:
#   cp runs/semantic_wide128/export.pt sample_data/segmenter.pt
if ! rendered runs/basic1000 test; then
  "$SEMCLI" synth --dataset runs/basic1000 --domain basic --seed 3 --split 800,100,100
fi
if ! rendered runs/basic800b train; then
  "$SEMCLI" synth --dataset runs/basic800b --domain basic --seed 4 --split 800,0,0
fi
SEM=runs/semantic_wide128 SEM_EPOCHS=16 SEM_CHANNELS=128
if [ "$(RUN=$SEM done_epochs)" -lt "$SEM_EPOCHS" ]; then
  if [ ! -f "$SEM/last.pt" ]; then
    "$SEMCLI" train --data runs/wide3500 --add-data runs/basic1000 --add-data runs/basic800b --out "$SEM" --no-augment \
      --from "$RUN/best.pt" --semantic-convs 3 --semantic-channels "$SEM_CHANNELS" --depth-inputs --paint-classes "" --trainable semantic --epochs "$SEM_EPOCHS" --batch-size 16 --optimizer adamw --lr 0.002 \
      --warmup-iters 100 --threads 2
  else
    "$SEMCLI" train --data runs/wide3500 --out "$SEM" --resume
  fi
fi
"$PY" -c "
from pathlib import Path
from semcli.segmentation.checkpoint import export_weights
print('exported epoch', export_weights(Path('$SEM/best.pt'), Path('$SEM/export.pt'))['epoch'], 'to $SEM/export.pt')"
# Sixteenth session: that head given the gravity inputs (--gravity-inputs on a depth-aware checkpoint keeps its
# weights; the new channels enter through zero weights) and trained on for a 5-epoch cosine at a quarter of the
# learning rate (validation 93.16 against 92.95%). Its best validation epoch is the shipped model:
#   cp runs/semantic_gravity128/export.pt sample_data/segmenter.pt
GRAV=runs/semantic_gravity128 GRAV_EPOCHS=5
if [ "$(RUN=$GRAV done_epochs)" -lt "$GRAV_EPOCHS" ]; then
  if [ ! -f "$GRAV/last.pt" ]; then
    "$SEMCLI" train --data runs/wide3500 --add-data runs/basic1000 --add-data runs/basic800b --out "$GRAV" --no-augment \
      --from "$SEM/export.pt" --gravity-inputs --paint-classes "" --trainable semantic --epochs "$GRAV_EPOCHS" \
      --batch-size 16 --optimizer adamw --lr 0.0005 --warmup-iters 50 --threads 2
  else
    "$SEMCLI" train --data runs/wide3500 --out "$GRAV" --resume
  fi
fi
"$PY" -c "
from pathlib import Path
from semcli.segmentation.checkpoint import export_weights
print('exported epoch', export_weights(Path('$GRAV/best.pt'), Path('$GRAV/export.pt'))['epoch'], 'to $GRAV/export.pt')"
# Twentieth session: 1,600 images of new wide-domain scenes (seed 31) joined to the training set and that head
# trained on for a 4-epoch cosine (validation 94.31 against 93.52%, depth-guided). Its best validation epoch was the
# shipped model until the twenty-second session (below) and is that session's start.
if ! rendered runs/wide1600 train; then
  "$SEMCLI" synth --dataset runs/wide1600 --seed 31 --split 1600,0,0
fi
MORE=runs/semantic_more MORE_EPOCHS=4
if [ "$(RUN=$MORE done_epochs)" -lt "$MORE_EPOCHS" ]; then
  if [ ! -f "$MORE/last.pt" ]; then
    "$SEMCLI" train --data runs/wide3500 --add-data runs/basic1000 --add-data runs/basic800b --add-data runs/wide1600 \
      --out "$MORE" --no-augment --from "$GRAV/export.pt" --paint-classes "" --trainable semantic \
      --epochs "$MORE_EPOCHS" --batch-size 16 --optimizer adamw --lr 0.0005 --warmup-iters 50 --threads 2
  else
    "$SEMCLI" train --data runs/wide3500 --out "$MORE" --resume
  fi
fi
"$PY" -c "
from pathlib import Path
from semcli.segmentation.checkpoint import export_weights
print('exported epoch', export_weights(Path('$MORE/best.pt'), Path('$MORE/export.pt'))['epoch'], 'to $MORE/export.pt')"
# Twenty-second session: 3,200 images of new wide-domain scenes (seeds 41 and 43) joined, and the class image's whole
# path (--trainable dense: backbone, FPN and head by the semantic loss, the instance branch kept) trained from that
# head on the mirrored images (--mirror) for a 4-epoch cosine. Its best validation epoch (4) blended half and half
# with the weights it started from (WiSE-FT; validation 94.67% against the tuned weights' 94.64%, and the real bag's
# wall corner 10.5% stairs against 20.6%) is the shipped model:
#   cp runs/semantic_dense_more/blend.pt sample_data/segmenter.pt
for seed in 41 43; do
  if ! rendered "runs/wide1600s$seed" train; then
    "$SEMCLI" synth --dataset "runs/wide1600s$seed" --seed "$seed" --split 1600,0,0
  fi
done
DENSE=runs/semantic_dense_more DENSE_EPOCHS=4
if [ "$(RUN=$DENSE done_epochs)" -lt "$DENSE_EPOCHS" ]; then
  if [ ! -f "$DENSE/last.pt" ]; then
    "$SEMCLI" train --data runs/wide3500 --add-data runs/basic1000 --add-data runs/basic800b --add-data runs/wide1600 \
      --add-data runs/wide1600s41 --add-data runs/wide1600s43 --out "$DENSE" --no-augment --mirror \
      --from "$MORE/export.pt" --paint-classes "" --trainable dense --epochs "$DENSE_EPOCHS" --batch-size 16 \
      --optimizer adamw --lr 0.0003 --warmup-iters 50 --threads 2
  else
    "$SEMCLI" train --data runs/wide3500 --out "$DENSE" --resume
  fi
fi
"$PY" -c "
from pathlib import Path
from semcli.segmentation.checkpoint import blend_weights
blend = blend_weights(Path('$MORE/export.pt'), Path('$DENSE/best.pt'), 0.5, Path('$DENSE/blend.pt'))
print('blended epoch', blend['epoch'], 'half and half with $MORE/export.pt to $DENSE/blend.pt')"
