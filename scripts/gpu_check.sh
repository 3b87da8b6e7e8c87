#!/usr/bin/env bash
# One prepared run for a CUDA machine: the CUDA tests, then the benchmark suite on device=cuda.
#
#   OUT=docs/bench bash scripts/gpu_check.sh        # needs a torch build with CUDA in $PY's environment
#
# Writes $OUT/cuda.json (medians of 5 runs after warm-up, with the card's name) and prints it.
set -euo pipefail
PY=${PY:-python}
OUT=${OUT:-docs/bench}
mkdir -p "$OUT"
$PY -c "import torch; assert torch.cuda.is_available(), 'no CUDA device visible to torch'; print(torch.cuda.get_device_name())"
$PY -m pytest -q -p no:cacheprovider tests/test_inputs_and_dtypes.py -k cuda
$PY scripts/bench.py --device cuda --repeats "${REPEATS:-5}" --json "$OUT/cuda.json"
