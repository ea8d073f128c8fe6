#!/usr/bin/env bash
# GPU benchmark run for terrajax: one CUDA machine, no network, nothing installed.
#
# Needs a Python with a CUDA build of JAX plus numpy, scipy, optax, matplotlib.
# Runs the suite from this source tree (PYTHONPATH=.), one process per
# benchmark under its own time limit, all merged into one JSON run record,
# and finishes within ~8 minutes (limits below sum to 450 s plus start-up).
#
#   bash benchmarks/gpu.sh [results_gpu.json]      # default benchmarks/results_gpu.json
#   PYTHON=/opt/venv/bin/python bash benchmarks/gpu.sh
#
# Then: python -m benchmarks plot benchmarks/results_gpu.json --outdir plots_gpu
set -euo pipefail

cd "$(dirname "$0")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export JAX_PLATFORMS=cuda
# Let XLA grow GPU memory as needed, so the allocator's peak is the sweep's own
# (the default preallocates 75 % of the card, which hides the footprint).
export XLA_PYTHON_CLIENT_PREALLOCATE=false
PY="${PYTHON:-python3}"
OUT="${1:-benchmarks/results_gpu.json}"
START=$SECONDS

echo "== nvidia-smi"; nvidia-smi || echo "(nvidia-smi failed)"
echo "== jax"
"$PY" - <<'PYEOF'
import jax
print("jax", jax.__version__, "devices:", jax.devices())
if jax.devices()[0].platform != "gpu":
    raise SystemExit("no GPU visible to JAX: is this a CUDA build of jaxlib?")
PYEOF
echo "== commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"

# name  limit_s  extra args. The first run appends a new record; the others
# merge into it (--into-last). A benchmark that overruns its limit is killed
# and the suite goes on (its entry is simply missing from the JSON).
first=1
bench() {
  local name="$1" limit="$2"; shift 2
  local into=()
  if [[ $first -eq 0 ]]; then into=(--into-last); fi
  echo "== $name (limit ${limit} s, elapsed $((SECONDS - START)) s)"
  if ! timeout --signal=TERM --kill-after=10 "$limit" \
      "$PY" -m benchmarks run --device gpu --only "$name" --out "$OUT" ${into[@]+"${into[@]}"} "$@"; then
    echo "!! $name failed or hit its ${limit} s limit"
  fi
  if [[ -f "$OUT" ]]; then first=0; fi
}

bench contact 70  --budget-s 25                    # 2**20 states f64/f32 vs NumPy, SciPy
bench sweep   200 --sweep-budget-s 185 --sizes 1e3,1e5,1e6,1e7,1e8   # float32, chunk 2**20
bench grad    50  --budget-s 15
bench profile 30  --budget-s 10
bench fit     60
bench limits  40

echo "== done in $((SECONDS - START)) s; results in $OUT"
"$PY" -m benchmarks plot "$OUT" --outdir benchmarks/plots_gpu || true
