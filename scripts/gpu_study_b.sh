#!/usr/bin/env bash
# Study B (end to end) at the `gpu` scale of sspe.experiments.scales on one CUDA GPU, in one call:
# generate the synthetic benchmark (cpu preset) if absent, then train and evaluate the twelve models
# (SSPE-r, -lc, -ours x holepuncher, eggbox x seeds 0, 1; the cpu-e2e recipe, the shipped model's)
# with three workers sharing the GPU, each scored through the test pipeline and in the oracle window.
#
#   bash scripts/gpu_study_b.sh [RESULTS_ROOT]      # default book/results
#   bash scripts/gpu_study_b.sh --dry-run           # the same code on a CPU at the quick scale
#
# --dry-run checks the script on a machine without a GPU: it generates the tiny benchmark in a
# temporary folder and runs the same Study B command at the quick scale (seconds per model), writing
# nothing under the repository; it prints where the files went and how many there are.
#
# Results go to RESULTS_ROOT/study_b/gpu/ (and study_c/gpu/end_to_end/), labelled with the device by
# their provenance; training runs to runs/experiments/study_b/gpu/. The run resumes when repeated.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT_ROOT=${1:-book/results}
PY=${PYTHON:-python3}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
if [ "${1:-}" = "--dry-run" ]; then
  TMP=$(mktemp -d)
  "$PY" data_scripts/make_synthetic.py --preset tiny --out "$TMP/synth_tiny" >/dev/null
  "$PY" -m sspe.experiments b --quick --data "$TMP/synth_tiny" --out "$TMP/results" --work "$TMP/work" \
    --workers 1 --no-progress
  N=$(find "$TMP/results" -name '*.json' | wc -l)
  [ "$N" -gt 0 ] || { echo "dry run: no result files under $TMP/results" >&2; exit 1; }
  echo "dry run: $N result files under $TMP/results"
  exit 0
fi
"$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA device: this script is for a GPU machine')"
if [ ! -f data/synth/cpu/.complete ]; then
  "$PY" data_scripts/make_synthetic.py --preset cpu --out data/synth/cpu --workers "$(nproc)"
fi
"$PY" -m sspe.experiments b --scale gpu --data data/synth/cpu --out "$OUT_ROOT" --workers 3 --no-progress
