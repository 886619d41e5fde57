"""The GPU guard's CPU half: a failed CUDA graph capture fails only that attempt (the cohort is
rerun once in a fresh worker with graphs off, one warning, a tag on its runs), a failed
trial's one-line error is the exception's first line, and the training step keeps no autograd
link that a capture would trip over."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from orchestrator.engine.dispatch import _error
from orchestrator.engine.sweepfile import load_sweep
from policies import ChunkDataset, PolicyConfig, training

ROOT = Path(__file__).resolve().parents[1]


def test_the_one_line_error_is_the_exceptions_first_line():
    err = ValueError("N_A: 30 exceeds N = 20\n  while allocating trial 1\n)")
    assert _error(err)[0] == "ValueError: N_A: 30 exceeds N = 20"
    assert _error(err)[1].endswith(")")  # the detail keeps the whole text
    assert _error(RuntimeError())[0] == "RuntimeError"


def test_a_ray_task_error_gives_the_raised_exceptions_line(ray_cluster):
    import ray

    def body():
        raise KeyError("first line\nsecond line")

    with pytest.raises(Exception) as caught:
        ray.get(ray.remote(body).remote())
    line, detail = _error(caught.value)
    assert line == "KeyError: 'first line\\nsecond line'"
    assert "raise KeyError" in detail  # the worker's traceback stays in the run's artifact


def test_the_optimizer_views_carry_no_autograd_link():
    """A view autograd tracks keeps its weight's gradient node alive, with the CUDA stream it
    was made on; capturing the step on another stream then fails inside autograd.grad."""
    cfg = PolicyConfig(obs_dim=4, hidden=8, depth=1)
    data = [ChunkDataset(torch.randn(32, 4), torch.randn(32, cfg.horizon, cfg.action_dim))]
    ens = training.Ensemble.initialise(cfg, [0], data)
    params = ens.set_trainable("all")
    adam = training.StackedAdamW(params, weight_decay=0.0)
    views = [v for member in adam._members for v in member[0]]
    assert views and all(v.grad_fn is None and not v.requires_grad for v in views)
    # ...and they still are the weights: the kernel's update lands in the stacked tensors.
    before = [p.detach().clone() for p in params]
    adam.step([torch.ones_like(p) for p in params], torch.tensor([1e-2]))
    assert all((p != b).all() for p, b in zip(params, before, strict=True))


@pytest.mark.slow
def test_a_failed_capture_reruns_the_cohort_with_graphs_off(tmp_path):
    """Every capture fails (ANCHORSWEEP_CAPTURE_FAULT): the sweep still finishes every trial,
    each cohort retried once, one warning line each, and its runs tagged."""
    from mlflow import MlflowClient

    sweep = ROOT / "sweeps" / "smoke_sim.yaml"
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(ANCHORSWEEP_CAPTURE_FAULT="1", ANCHORSWEEP_BASE_CACHE=str(tmp_path / "bases"))
    cmd = [sys.executable, "-m", "orchestrator", "sweep", str(sweep), "--tracking-uri", uri]
    cmd += ["--reports-dir", str(tmp_path), "--num-cpus", "1"]
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    warnings = [line for line in out.stderr.splitlines() if "graph capture failed" in line]
    assert len(warnings) == 1, out.stderr[-3000:]  # one cohort: one CPU slot, two trials
    assert "GraphCaptureError: CUDA graph capture of" in warnings[0]
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(load_sweep(sweep).name)
    runs = client.search_runs([exp.experiment_id], "tags.`anchorsweep.role` = 'trial'")
    assert len(runs) == 2
    assert {r.info.status for r in runs} == {"FINISHED"}
    assert {r.data.tags.get("cuda_graph") for r in runs} == {"fallback"}
