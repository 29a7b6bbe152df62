#!/usr/bin/env bash
# Table 1's two variants on the real data (LINEMOD, Occlusion LINEMOD) on one CUDA GPU, unattended,
# in about 10 minutes: SSPE-r and SSPE-ours x the paper's 8 objects at the paper preset (640 x 480,
# ResNet-18, batch 32), each trained for STEPS optimiser steps, then scored by sspe.evaluate (the
# head and RANSAC voting + PnP on the same vectors) on MAX_IMAGES images of the LINEMOD and the
# Occlusion LINEMOD test sets with PVNet's diameters, the paper's protocol.
#
#   bash scripts/gpu_table1.sh [RESULTS_ROOT]      # default book/results/real
#   bash scripts/gpu_table1.sh --dry-run           # the same loop on a CPU at the tiny scale
#
# STEPS (default 150) is a check of the real-data path and a measurement of its throughput, not the
# paper's schedule (300 epochs, chapter 10): the recall of 150 steps is not the paper's. Raise STEPS
# (and the time) for a real run; every run resumes when repeated.
#
# Needs data/lm (train_pbr, test) and data/lmo (test) in BOP layout: data_scripts/download_bop.py.
# Result files: RESULTS_ROOT/{lm,lmo}/<variant>_<object>.json, each with its provenance (device,
# versions, command); runs/real/<variant>/<object>/ holds each run (log.jsonl has images/s per
# step). At the end the script prints the median training throughput (images/s) of each run.
#
# --dry-run checks the script on a machine without a GPU: it generates the tiny synthetic benchmark
# in a temporary folder and runs the same loop there (2 objects, preset tiny, 2 steps, its test_lm
# and test_lmo splits), writing nothing under the repository; it prints where the files went.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
VARIANTS="SSPE-r SSPE-ours"
OBJECTS="ape can cat driller duck eggbox glue holepuncher"
if [ "${1:-}" = "--dry-run" ]; then
  TMP=$(mktemp -d)
  "$PY" data_scripts/make_synthetic.py --preset tiny --out "$TMP/synth" >/dev/null
  LM=$TMP/synth LMO=$TMP/synth LM_SPLIT=test_lm LMO_SPLIT=test_lmo TRAIN_SPLIT=train
  PRESET=tiny STEPS=2 MAX_IMAGES=2 OBJECTS="holepuncher glue" DEVICE=cpu DIAMETERS=models_info
  OUT_ROOT=$TMP/results RUNS=$TMP/runs
else
  "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA device: this script is for a GPU machine (--dry-run checks it on a CPU)')"
  for d in data/lm data/lmo; do
    [ -d "$d" ] || { echo "gpu_table1.sh: $d is missing: python data_scripts/download_bop.py ${d#data/} --out data/" >&2; exit 2; }
  done
  LM=data/lm LMO=data/lmo LM_SPLIT=test LMO_SPLIT=test TRAIN_SPLIT=train_pbr
  PRESET=paper STEPS=${STEPS:-150} MAX_IMAGES=${MAX_IMAGES:-200} DEVICE=cuda DIAMETERS=pvnet
  OUT_ROOT=${1:-book/results/real} RUNS=runs/real
fi
mkdir -p "$OUT_ROOT/lm" "$OUT_ROOT/lmo"
for variant in $VARIANTS; do
  for object in $OBJECTS; do
    run="$RUNS/$variant/$object"
    "$PY" -m sspe.train --preset "$PRESET" --variant "$variant" --object "$object" --data "$LM" \
      --set train.split="\"$TRAIN_SPLIT\"" --set train.max_steps="$STEPS" --out "$run" --device "$DEVICE" --resume
    "$PY" -m sspe.evaluate --checkpoint "$run/last.pt" --data "$LM" --split "$LM_SPLIT" --device "$DEVICE" \
      --diameter-source "$DIAMETERS" --max-images "$MAX_IMAGES" --out "$OUT_ROOT/lm/${variant}_${object}.json"
    "$PY" -m sspe.evaluate --checkpoint "$run/last.pt" --data "$LMO" --split "$LMO_SPLIT" --device "$DEVICE" \
      --diameter-source "$DIAMETERS" --max-images "$MAX_IMAGES" --out "$OUT_ROOT/lmo/${variant}_${object}.json"
  done
done
"$PY" - "$RUNS" <<'EOF'
import json, statistics, sys
from pathlib import Path
for log in sorted(Path(sys.argv[1]).glob("*/*/log.jsonl")):
    rates = [r["images_per_s"] for r in map(json.loads, log.read_text().splitlines()) if "images_per_s" in r]
    if rates:
        print(f"{log.parent.parent.name:>10} {log.parent.name:>12}: {statistics.median(rates):8.1f} images/s (median of {len(rates)} steps)")
EOF
N=$(find "$OUT_ROOT" -name '*.json' | wc -l)
[ "$N" -gt 0 ] || { echo "no result files under $OUT_ROOT" >&2; exit 1; }
if [ "${1:-}" = "--dry-run" ]; then echo "dry run: $N result files under $OUT_ROOT"; else echo "$N result files under $OUT_ROOT"; fi
