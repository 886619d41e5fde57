"""One file that carries a SQLite store to another machine, so a sweep or study cut by a job's
time limit resumes there: `anchorsweep archive OUT` after the job, `--resume-from OUT` on the
next machine.

The archive (a gzipped tar) holds what resume and the reports read, and nothing a resume can do
without:
- `store.db`: the SQLite store, copied through SQLite's online backup (a consistent copy, even
  while a driver writes to it);
- every artifact of the store's runs except the trial runs' own (spec.json, arrays.npz, the
  two maps and the logged policy, which the dashboard shows and nothing reads back; a trial's
  policy stays on the machine that trained it): the parent runs' sweep and study
  files, trial lists and reports, and the pretrained bases' checkpoints (a worker on the new
  machine trains a base its cache lacks again, the same on the same kind of device);
- `archive.json`: the artifact root the store was written under, which restoring rewrites to the
  new one (MLflow records absolute artifact locations), and the counts.
"""

from __future__ import annotations

import io
import json
import os
import sqlite3
import tarfile
import tempfile
from pathlib import Path

from orchestrator.engine.errors import BadInput
from orchestrator.engine.tracking import TAG_ROLE, artifact_root, sqlite_path

STORE = "store.db"
MANIFEST = "archive.json"
ARTIFACTS = "artifacts"
LIMIT_BYTES = 16 * 2**20
"""An archive larger than this is written with a warning: a job's way out may cap file sizes."""

LOCATIONS = (
    ("experiments", "artifact_location"), ("runs", "artifact_uri"),
    ("logged_models", "artifact_location"),
)  # fmt: skip
"""The columns where MLflow's SQL store keeps absolute artifact locations."""


def _database(uri: str, flag: str) -> Path:
    db = sqlite_path(uri)
    if db is None:
        raise BadInput(
            flag,
            "",
            "an archive carries a SQLite store (sqlite:///PATH); a database server is "
            "reached from every machine as it is",
        )
    return db


def _trial_runs(db: sqlite3.Connection) -> set[str]:
    """The ids of the trial runs and of the policies they logged (each its own artifact folder,
    models/<model id>/ beside the runs')."""
    rows = db.execute("select run_uuid from tags where key = ? and value = 'trial'", (TAG_ROLE,))
    runs = {r[0] for r in rows}
    models = db.execute("select model_id, source_run_id from logged_models").fetchall()
    return runs | {model for model, run in models if run in runs}


def write_archive(uri: str, out: Path) -> dict:
    """Writes the archive of the store at `uri` to `out`, whole or not at all; returns its
    manifest with its size in bytes."""
    db = _database(uri, "--tracking-uri")
    if not db.is_file():
        raise BadInput("--tracking-uri", "", f"no store at {db.name}: nothing to archive")
    root = artifact_root(uri)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / STORE
        src, dst = sqlite3.connect(db), sqlite3.connect(copy)
        with dst:
            src.backup(dst)
        trials = _trial_runs(dst)
        src.close()
        dst.close()
        artifacts = [
            p for p in sorted(root.rglob("*"))
            if p.is_file() and not trials & set(p.relative_to(root).parts)
        ] if root.is_dir() else []  # fmt: skip
        manifest = {"artifact_root": root.as_uri(), "artifacts": len(artifacts)}
        part = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        with tarfile.open(part, "w:gz") as tar:
            tar.add(copy, STORE)
            for p in artifacts:
                tar.add(p, f"{ARTIFACTS}/{p.relative_to(root).as_posix()}")
            text = json.dumps(manifest, indent=1).encode()
            info = tarfile.TarInfo(MANIFEST)
            info.size = len(text)
            tar.addfile(info, io.BytesIO(text))
        os.replace(part, out)
    return {**manifest, "bytes": out.stat().st_size}


def restore_archive(archive: Path, uri: str) -> dict:
    """Unpacks `archive` into the store `uri` names (which must not exist yet) and its artifact
    folder, and points the store's artifact locations there. Returns the archive's manifest."""
    db = _database(uri, "--tracking-uri")
    if not archive.is_file():
        raise BadInput("--resume-from", "", f"{archive.name} is not a file")
    if db.exists():
        raise BadInput(
            "--resume-from",
            "",
            f"{db.name} exists already: resume from it without --resume-from, or restore into "
            "another --tracking-uri",
        )
    try:
        tar = tarfile.open(archive, "r:gz")
        names = set(tar.getnames())
    except (tarfile.TarError, OSError, EOFError) as e:
        raise BadInput("--resume-from", "", f"{archive.name} is not an archive ({e})") from None
    with tar:
        if not {STORE, MANIFEST} <= names:
            raise BadInput("--resume-from", "", f"{archive.name} holds no {STORE}: not an archive")
        manifest = json.loads(tar.extractfile(MANIFEST).read())
        root = artifact_root(uri)
        db.parent.mkdir(parents=True, exist_ok=True)
        part = db.with_name(f".{db.name}.{os.getpid()}.tmp")
        # The data filter refuses absolute paths, links out of the folder and device files.
        for member in tar.getmembers():
            if member.name.startswith(f"{ARTIFACTS}/"):
                member.name = member.name[len(ARTIFACTS) + 1 :]
                tar.extract(member, root, filter="data")
        part.write_bytes(tar.extractfile(STORE).read())
    with sqlite3.connect(part) as con:
        old, new = manifest["artifact_root"], root.as_uri()
        for table, column in LOCATIONS:
            con.execute(
                f"update {table} set {column} = ? || substr({column}, ?) "
                f"where substr({column}, 1, ?) = ?",
                (new, len(old) + 1, len(old), old),
            )
    con.close()
    os.replace(part, db)
    return manifest
