"""Multi-GPU spreading without GPUs: a local Ray cluster declaring fake GPUs must get
cohorts_per_gpu cohort tasks per GPU at a time, every GPU used, and every slot kept busy by the
driver."""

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
    ray.init(address="local", num_cpus=4, num_gpus=GPUS, include_dashboard=False, log_to_driver=False)
    from orchestrator.engine.cluster import describe
    from orchestrator.engine.dispatch import run_cohorts
    from workers.spec import TrialSpec
    cluster = describe(ray, PER_GPU)
    specs = [
        TrialSpec(kind="surrogate", task="surrogate", method="anchor", N=100, K=10, seed=s,
                  surrogate={"n_eval": 60000})
        for s in range(8)
    ]
    out = [{"id": r.trial_id, **r.placement} for r in run_cohorts([[s] for s in specs], cluster)]
    print(json.dumps({"device": cluster.device, "slots": cluster.slots, "out": out}))
    """
)


def _peak(spans) -> int:
    """Most spans (start, end) open at one moment."""
    events = sorted([(s, 1) for s, _ in spans] + [(e, -1) for _, e in spans])
    busy, peak = 0, 0
    for _, step in events:
        busy += step
        peak = max(peak, busy)
    return peak


@pytest.mark.slow
@pytest.mark.parametrize("gpus, per_gpu", [(4, 1), (2, 2)])
def test_cohorts_spread_over_gpus_and_every_slot_stays_busy(tmp_path, gpus, per_gpu):
    script = SCRIPT.replace("GPUS", str(gpus)).replace("PER_GPU", str(per_gpu))
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["device"] == "cuda" and report["slots"] == gpus * per_gpu == 4
    out = report["out"]
    assert len(out) == 8 and len({o["id"] for o in out}) == 8
    assert all(len(o["gpu_ids"]) == 1 for o in out)
    spans: dict[str, list] = {}
    for o in out:
        spans.setdefault(o["gpu_ids"][0], []).append((o["start"], o["end"]))
    assert sorted(spans) == [str(g) for g in range(gpus)]
    # Never more than per_gpu cohorts on one GPU, and the driver keeps a task queued per slot,
    # so at some moment every slot runs one.
    assert all(_peak(s) <= per_gpu for s in spans.values())
    assert _peak([(o["start"], o["end"]) for o in out]) == 4
