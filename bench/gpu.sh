#!/usr/bin/env bash
# make bench-gpu: the GPU campaign in one go (bench/README.md says how the wheels get there).
#   1. bench.check_graph: CUDA graph replay equals kernel-by-kernel launches (else graphs off,
#      or only the control step's);
#   2. each of STEPS in order (default: gpu_smoke bench_sim bench_train profile_cohort bench_sweep sweeps/anchor_count.yaml):
#      a bench module, or a sweep file run through the real engine (MLflow in a SQLite store,
#      report under bench/results/<sweep>_gpu/), each timed into bench/results/steps_gpu.txt;
#      arguments follow the name with ':' for spaces (sweeps/anchor_count.yaml:--cohorts-per-gpu:2).
# GPU utilisation and memory are sampled every 2 s into bench/results/gpu_util_gpu.log, and
# everything lands in bench/results/gpu_campaign.tgz (and is copied into ARCHIVE_DIR when that is set).
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-python3}
R=bench/results
mkdir -p "$R"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$R/gpu_info.txt"
nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used --format=csv,nounits -l 2 > "$R/gpu_util_gpu.log" 2>&1 &
mon=$!
stamp() { echo "== $(date +%T) $*"; }
# CHECK_GRAPH=0 skips the check (about 2 minutes with a cold kernel compile); the check holds
# for the package versions it ran on, so skip it only on those.
if [[ ${CHECK_GRAPH:-1} == 1 ]]; then
    stamp check_graph
    $PY -m bench.check_graph
    case $? in
        0) ;;  # checked here: the graphs stay as set (on by default)
        3) echo "control-step graphs off for this campaign"; export ANCHORSWEEP_CONTROL_GRAPH=0 ;;
        *) echo "CUDA graphs off for this campaign"; export ANCHORSWEEP_CUDA_GRAPH=0 ;;
    esac
fi
for step in ${STEPS:-gpu_smoke bench_sim bench_train profile_cohort bench_sweep sweeps/anchor_count.yaml}; do
    stamp "$step"
    start=$SECONDS
    # Arguments follow the name, ':' for each space: bench_sim:--worlds:1024:8192.
    name=${step%%:*}
    args=""
    [[ $step == *:* ]] && args=${step#*:} && args=${args//:/ }
    if [[ $name == *.yaml ]]; then
        # The report goes to $R/<sweep name>_gpu/, named like the JSON results.
        stem=$($PY -c "import sys; from orchestrator.engine.sweepfile import load_sweep; print(load_sweep(sys.argv[1]).name)" "$name")
        store="sqlite:///$R/mlflow_gpu.db"
        # Cut short (STEP_TIMEOUT): the report of the trials that finished; rerunning the step
        # on the same machine resumes from the store.
        timeout "${STEP_TIMEOUT:-1200}" $PY -m orchestrator sweep "$name" $args \
            --tracking-uri "$store" --reports-dir "$R" ||
            { echo "$step exited $?"; $PY -m orchestrator report "$name" --tracking-uri "$store" --reports-dir "$R" >/dev/null; }
        if [[ -n $stem && -d $R/$stem ]]; then
            rm -rf "$R/${stem}_gpu" && mv "$R/$stem" "$R/${stem}_gpu" && echo "Report moved to $R/${stem}_gpu/"
        fi
    else
        timeout "${STEP_TIMEOUT:-1200}" $PY -m "bench.$name" $args || echo "$step exited $?"
    fi
    echo "$step wall $((SECONDS - start)) s" | tee -a "$R/steps_gpu.txt"
done
stamp done
kill $mon 2>/dev/null; wait $mon 2>/dev/null
# Written outside $R, then moved in: tar warns "file changed as we read it" when its own output
# grows in the folder it archives (the sampler is stopped first for the same reason).
tmp=$(mktemp)
tar czf "$tmp" -C "$R" --exclude gpu_campaign.tgz . && chmod 644 "$tmp" && mv "$tmp" "$R/gpu_campaign.tgz"
[ -n "${ARCHIVE_DIR:-}" ] && cp "$R/gpu_campaign.tgz" "$ARCHIVE_DIR"/
exit 0
