#!/usr/bin/env bash
# Study B (end to end) at the `gpu` scale of sspe.experiments.scales on one CUDA GPU, in one call:
# generate the synthetic benchmark (cpu preset) if absent, then train and evaluate the six models
# (SSPE-r, -lc, -ours x holepuncher, eggbox) with three workers sharing the GPU.
#
#   bash scripts/gpu_study_b.sh [RESULTS_ROOT]      # default book/results
#
# Results go to RESULTS_ROOT/study_b/gpu/ (and study_c/gpu/end_to_end/), labelled with the device by
# their provenance; training runs to runs/experiments/study_b/gpu/. The run resumes when repeated.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT_ROOT=${1:-book/results}
PY=${PYTHON:-python3}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
"$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA device: this script is for a GPU machine')"
if [ ! -f data/synth/cpu/.complete ]; then
  "$PY" data_scripts/make_synthetic.py --preset cpu --out data/synth/cpu --workers "$(nproc)"
fi
"$PY" -m sspe.experiments b --scale gpu --data data/synth/cpu --out "$OUT_ROOT" --workers 3 --no-progress
