#!/usr/bin/env bash
# make bench-gpu: every benchmark in one call on a GPU machine (see bench/README.md for how the
# wheels get there). Results land in bench/results/*_gpu.json and, on the lent machine, in $OUT.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-python3}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
( while sleep 2; do nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader,nounits; done ) > bench/results/gpu_util.log 2>&1 &
mon=$!
for b in ${BENCHES:-bench_sim bench_train bench_sweep}; do
    echo "== $b"
    timeout "${BENCH_TIMEOUT:-300}" $PY -m bench.$b ${BENCH_ARGS:-} || echo "$b exited $?"
done
kill $mon 2>/dev/null
[ -n "${OUT:-}" ] && cp bench/results/*_gpu.json bench/results/gpu_util.log "$OUT"/ 2>/dev/null
exit 0
