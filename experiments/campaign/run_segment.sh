#!/usr/bin/env bash
# One segment of the training campaign (experiments/campaign/README.md): starts the run, or resumes it
# when $RUNS/campaign/run/last.pt exists, and stops by itself (with a checkpoint) after MINUTES.
#   RUNS=/work/runs [THREADS=1] [NICE=19] experiments/campaign/run_segment.sh MINUTES [EXTRA OPTIONS...]
# EXTRA OPTIONS go to `placerec train` (segment 2: --real-augment; a resume keeps the recorded
# augmentation, so later segments need not repeat it). THREADS / NICE: segment 1 ran 2 / 5, segment 2 1 / 19.
# Any segment may be killed at any moment: the next one resumes from the last checkpoint (written every
# 5 minutes and at each epoch's end), on the same schedule. Run from the root of the checkout whose code
# trains (python -m: that checkout, not the installed one).
set -euo pipefail
MINUTES=${1:?usage: run_segment.sh MINUTES [EXTRA OPTIONS...]}
shift
THREADS=${THREADS:-1}
NICE=${NICE:-19}
RUNS=${RUNS:-/work/runs}
S=${SHARED_DATA:-../shared/data}
RUN=$RUNS/campaign/run
resume=()
[ -f "$RUN/last.pt" ] && resume=(--resume)
OMP_NUM_THREADS=$THREADS MKL_NUM_THREADS=$THREADS exec nice -n "$NICE" python -m service.cli.app train \
  --data-all "$RUNS/ds_fr1_head60" --data-all "$RUNS/ds_lounge" \
  --dense-val "rpy=tum:$S/tum/rgbd_dataset_freiburg1_rpy" \
  --dense-val "livingroom=redwood:$S/icl_nuim/livingroom1_clean_micro" --dense-select rpy \
  --variant cpu_fast --init model/weights/cpu/checkpoint.pt --out "$RUN" \
  --recipe two_stage --epochs 60 --queries-per-epoch 100 --batch-size 2 --min-positives 1 \
  --mining-every 2 --mining-start 2 --mining-frames 300 \
  --rerank-epochs 3 --rerank-share 0 --rerank-batch-size 8 --rerank-loss listwise \
  --lr 1e-4 --lr-min 1e-7 --freeze-batchnorm --val-every 2 --patience 4 \
  --seed 0 --max-minutes "$MINUTES" --threads "$THREADS" --no-progress "${resume[@]}" "$@"
