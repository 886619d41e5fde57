"""The archive that carries a cut study to another machine: cut after its first sweep, archived,
restored into a new folder and resumed, a study gives the index of an uncut run; the archive
leaves the trial runs' own files out and points the restored store at its new folder; what it
refuses, it refuses in one line."""

from __future__ import annotations

import shutil
import tarfile

import pytest

from orchestrator.cli import main
from orchestrator.engine.archive import MANIFEST, STORE
from orchestrator.engine.sweep import SweepOptions, run_sweep
from orchestrator.study import run as run_module
from orchestrator.study.file import load_study
from orchestrator.study.run import run_study
from tests.test_study import _client, _surrogate_study, assert_each_study_trial_exactly_once


def _store(template, folder) -> str:
    folder.mkdir(parents=True)
    shutil.copy(template, folder / "mlflow.db")
    return f"sqlite:///{folder}/mlflow.db"


def test_a_cut_study_archived_restored_elsewhere_and_resumed_gives_the_uncut_index(
    tmp_path, sqlite_template, ray_cluster, monkeypatch, capsys
):
    path = _surrogate_study(tmp_path)
    study = load_study(path)
    uncut_store = _store(sqlite_template, tmp_path / "uncut")
    uncut = run_study(study, SweepOptions(uncut_store, reports_dir=tmp_path / "uncut" / "reports"))

    cut_uri = _store(sqlite_template, tmp_path / "job1")
    started = []

    def interrupted_after_one(sweep, *args, **kwargs):
        if started:
            raise KeyboardInterrupt  # the job's time limit, right after the first sweep
        started.append(sweep.name)
        return run_sweep(sweep, *args, **kwargs)

    monkeypatch.setattr(run_module, "run_sweep", interrupted_after_one)
    with pytest.raises(KeyboardInterrupt):
        run_study(study, SweepOptions(cut_uri, reports_dir=tmp_path / "job1" / "reports"))
    monkeypatch.undo()
    archive = tmp_path / "out" / "study.tar.gz"
    assert main(["archive", str(archive), "--tracking-uri", cut_uri]) == 0
    shutil.rmtree(tmp_path / "job1")  # the machine is gone: only the archive is left

    new_uri = f"sqlite:///{tmp_path / 'job2' / 'store' / 'mlflow.db'}"
    capsys.readouterr()
    args = ["study", str(path), "--tracking-uri", new_uri, "--resume-from", str(archive)]
    assert main([*args, "--reports-dir", str(tmp_path / "job2" / "reports")]) == 0
    out = capsys.readouterr().out
    first = study.sweeps[0][1]
    assert f"{first.name}: {len(first.trials)} trials, 0 run now" in out  # not run again
    assert_each_study_trial_exactly_once(new_uri, study)

    resumed = run_study(study, SweepOptions(new_uri, reports_dir=tmp_path / "job2" / "reports"))
    assert resumed.ran == 0
    assert resumed.index.overview == uncut.index.overview
    assert resumed.index.checks == uncut.index.checks


def test_the_archive_holds_the_store_and_the_parents_files_and_is_restored_in_its_new_place(
    tmp_path, sqlite_template, ray_cluster
):
    sweep_file = tmp_path / "s.yaml"
    sweep_file.write_text("name: arch\nbase: surrogate\naxes: {K: [2, 4]}\nseeds: 1\n")
    uri = _store(sqlite_template, tmp_path / "a")
    assert (
        main(["sweep", str(sweep_file), "--tracking-uri", uri, "--reports-dir", str(tmp_path)]) == 0
    )
    archive = tmp_path / "a.tar.gz"
    assert main(["archive", str(archive), "--tracking-uri", uri]) == 0
    with tarfile.open(archive) as tar:
        names = tar.getnames()
    assert STORE in names and MANIFEST in names
    assert any(n.endswith("/sweep.yaml") for n in names)  # the parent run's files
    assert not any(n.endswith(("/spec.json", "/anchor_map.png")) for n in names)  # no trial's

    new = tmp_path / "b" / "mlflow.db"
    assert main(["sweep", str(sweep_file), "--tracking-uri", f"sqlite:///{new}",
                 "--resume-from", str(archive), "--reports-dir", str(tmp_path)]) == 0  # fmt: skip
    client = _client(f"sqlite:///{new}")
    exp = client.get_experiment_by_name("arch")
    assert exp.artifact_location.startswith((tmp_path / "b").resolve().as_uri())
    archived, resumed = client.search_runs(
        [exp.experiment_id], "tags.`anchorsweep.role` = 'sweep'", order_by=["start_time ASC"]
    )
    got = client.download_artifacts(archived.info.run_id, "sweep.yaml", str(tmp_path))
    assert "name: arch" in open(got).read()


def test_what_the_archive_refuses_it_refuses_in_one_line(tmp_path, sqlite_uri, capsys):
    bad = tmp_path / "not.tar.gz"
    bad.write_text("no archive")
    sweep = tmp_path / "s.yaml"
    sweep.write_text("name: arch_bad\nbase: surrogate\nseeds: 1\n")
    cases = [
        (["archive", str(tmp_path / "x.tar.gz"), "--tracking-uri", "http://127.0.0.1:1"],
         "--tracking-uri"),
        (["sweep", str(sweep), "--tracking-uri", sqlite_uri, "--resume-from", str(bad)],
         "exists already"),
        (["sweep", str(sweep), "--tracking-uri", f"sqlite:///{tmp_path}/new.db",
          "--resume-from", str(bad)], "not an archive"),
    ]  # fmt: skip
    for argv, said in cases:
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and said in err, err
    assert not (tmp_path / "new.db").exists() and not (tmp_path / "x.tar.gz").exists()
