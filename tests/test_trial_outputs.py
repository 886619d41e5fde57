"""What a sim trial leaves in the store besides its metrics: its demonstrations as an MLflow
dataset input, its policy as a logged model, read back from a real SQLite store after a tiny
sweep."""

from __future__ import annotations

import json
import secrets
import tarfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.engine.archive import restore_archive
from orchestrator.engine.tracking import CONFIG_FILE, POLICY_FILE, checkpoint_config
from sim.dataset import Demos
from workers.sim_cohort import describe_demos

SWEEP = "base: franka_debug\nset:\n  method: aca\n  N: 10\n  K: 2\n  eval.episodes_per_region: 2\n"


@pytest.fixture(scope="module")
def swept(tmp_path_factory, sqlite_template, ray_cluster):
    """One tiny aca trial (anchors, probes and boundary demonstrations) swept into a SQLite
    store: (the store's URI, the trial's spec, its run)."""
    from mlflow import MlflowClient

    from orchestrator.engine.sweep import SweepOptions, run_sweep
    from orchestrator.engine.sweepfile import load_sweep

    folder = tmp_path_factory.mktemp("swept")
    (folder / "mlflow.db").write_bytes(sqlite_template.read_bytes())
    uri = f"sqlite:///{folder}/mlflow.db"
    name = f"outputs_{secrets.token_hex(4)}"
    (folder / "s.yaml").write_text(f"name: {name}\n{SWEEP}")
    sweep = load_sweep(folder / "s.yaml")
    summary = run_sweep(sweep, SweepOptions(uri, reports_dir=folder / "reports"))
    assert (summary.ran, summary.failures) == (1, ())
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(name).experiment_id
    (run,) = client.search_runs([exp], "tags.`anchorsweep.role` = 'trial'")
    return uri, sweep.specs[0], run


def test_a_trials_demonstrations_are_its_training_dataset(swept):
    _, spec, run = swept
    (found,) = run.inputs.dataset_inputs
    assert [(t.key, t.value) for t in found.tags] == [("mlflow.data.context", "training")]
    data = found.dataset
    assert data.name == f"demos-{spec.trial_id}" and data.source_type == "code"
    assert len(data.digest) == 16 and int(data.digest, 16) >= 0
    profile = json.loads(data.profile)
    assert {k: profile[k] for k in ("demonstrations", "anchor", "probe", "boundary")} == {
        "demonstrations": spec.N, "anchor": spec.N_A, "probe": spec.N_probe, "boundary": spec.N_bd,
    }  # fmt: skip
    assert profile["attempts"] == run.data.metrics["demo_attempts"] and profile["steps"] > spec.N
    assert json.loads(data.source)["tags"]["trial_id"] == spec.trial_id


def test_a_trials_policy_is_a_logged_model_with_its_checkpoint_and_config(swept, tmp_path):
    from mlflow import MlflowClient
    from mlflow.artifacts import download_artifacts
    from mlflow.entities import LoggedModelStatus

    from policies import load_checkpoint

    uri, spec, run = swept
    client = MlflowClient(uri)
    (output,) = run.outputs.model_outputs
    model = client.get_logged_model(output.model_id)
    assert model.source_run_id == run.info.run_id and model.status == LoggedModelStatus.READY
    assert model.name == run.info.run_name and model.tags["trial_id"] == spec.trial_id
    assert model.model_type == "policy"
    assert json.loads(model.params["hidden"]) == spec.train.hidden == 32
    folder = Path(download_artifacts(artifact_uri=model.artifact_location, dst_path=str(tmp_path)))
    config = json.loads((folder / CONFIG_FILE).read_text())
    assert config["trial_id"] == spec.trial_id and config["spec"] == spec.model_dump(mode="json")
    assert (
        config["policy"]["depth"] == spec.train.depth and config["lora"]["rank"] == spec.lora.rank
    )
    policy = load_checkpoint(folder / POLICY_FILE)  # the trained policy, whole
    assert policy.ensemble.cfg.hidden == 32 and policy.ensemble.lora is not None
    assert checkpoint_config((folder / POLICY_FILE).read_bytes()) == {
        k: config[k] for k in ("format", "policy", "lora")
    }


def test_the_archive_leaves_the_trials_policies_behind_and_repoints_what_it_restores(
    swept, tmp_path
):
    from mlflow import MlflowClient

    from orchestrator.cli import main

    uri, _, run = swept
    (output,) = run.outputs.model_outputs
    archive = tmp_path / "a.tar.gz"
    assert main(["archive", str(archive), "--tracking-uri", uri]) == 0
    with tarfile.open(archive) as tar:
        assert not [n for n in tar.getnames() if output.model_id in n]  # no trial's checkpoint
    new = tmp_path / "b" / "mlflow.db"
    restore_archive(archive, f"sqlite:///{new}")
    moved = MlflowClient(f"sqlite:///{new}").get_logged_model(output.model_id)
    assert moved.artifact_location.startswith((tmp_path / "b").resolve().as_uri())


def _demos(obs, actions, lengths) -> Demos:
    rng, m = np.random.default_rng(0), len(lengths)
    ones = np.ones(m, np.int64)
    return Demos(obs, actions, np.array(lengths), rng.random((m, 2)), rng.random((m, 2)),
                 ones.astype(bool), ones)  # fmt: skip


def test_the_digest_is_of_the_data_not_its_padding():
    rng, lengths = np.random.default_rng(1), [4, 6]
    obs, actions = rng.random((2, 6, 3), np.float32), rng.random((2, 6, 7), np.float32)
    obs[0, 4:], actions[0, 4:] = 0, 0  # zero past each end, as collected
    digest = describe_demos([("anchor", _demos(obs, actions, lengths))])["digest"]
    padded = [np.pad(a, ((0, 0), (0, 3), (0, 0))) for a in (obs, actions)]
    assert describe_demos([("anchor", _demos(*padded, lengths))])["digest"] == digest
    assert describe_demos([("probe", _demos(obs, actions, lengths))])["digest"] != digest
    actions[1, 5, 2] += 1e-6  # the last step of the longer episode
    assert describe_demos([("anchor", _demos(obs, actions, lengths))])["digest"] != digest
