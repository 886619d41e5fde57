"""Multi-GPU spreading without GPUs: a local Ray cluster declaring four fake GPUs must get one
cohort task per GPU at a time, every GPU used, and all four kept busy by the driver."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import json, os
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    import ray
    ray.init(address="local", num_cpus=4, num_gpus=4, include_dashboard=False, log_to_driver=False)
    from orchestrator.cluster import describe
    from orchestrator.dispatch import run_specs
    from workers.spec import TrialSpec
    cluster = describe(ray)
    specs = [
        TrialSpec(kind="surrogate", task="surrogate", method="anchor", N=100, K=10, seed=s,
                  surrogate={"n_eval": 60000})
        for s in range(8)
    ]
    out = [{"id": r.trial_id, **r.placement} for r in run_specs(specs, cluster, cohort_size=1)]
    print(json.dumps({"device": cluster.device, "slots": cluster.slots, "out": out}))
    """
)


@pytest.mark.slow
def test_cohorts_spread_one_per_gpu_and_all_gpus_stay_busy(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["device"] == "cuda" and report["slots"] == 4
    out = report["out"]
    assert len(out) == 8 and len({o["id"] for o in out}) == 8
    assert all(len(o["gpu_ids"]) == 1 for o in out)
    per_gpu: dict[str, list] = {}
    for o in out:
        per_gpu.setdefault(o["gpu_ids"][0], []).append((o["start"], o["end"]))
    assert sorted(per_gpu) == ["0", "1", "2", "3"]
    for spans in per_gpu.values():
        spans.sort()
        assert all(a_end <= b_start for (_, a_end), (b_start, _) in zip(spans, spans[1:]))
    # The driver keeps a task queued per slot: at some moment all four GPUs run a cohort.
    events = sorted([(s, 1) for o in out for s in [o["start"]]] + [(o["end"], -1) for o in out])
    busy, peak = 0, 0
    for _, step in events:
        busy += step
        peak = max(peak, busy)
    assert peak == 4
