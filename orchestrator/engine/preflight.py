"""The preflight of a run: every place it will write, checked before the store is opened or Ray
starts, so that a folder it cannot write is one line and exit code 2 rather than a traceback
after every trial ran (the reports are written last) or minutes of a store's retries.

Nothing is written: a folder is judged by os.access (which sees a read-only mount as well as
the permission bits) and its free space, and one that does not exist yet by the nearest folder
above it, where it would be created.
"""

from __future__ import annotations

import argparse
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

from orchestrator.engine.errors import BadInput
from orchestrator.engine.tracking import artifact_root, sqlite_path

TRIAL_BYTES = 256 * 2**10
"""A rough upper bound of what one trial adds on disk: its artifacts (spec.json, arrays.npz, two
PNG maps: tens of KB) and its params, metrics and curves in a SQLite store (about as much)."""
MODEL_BYTES = 4 * 2**20
"""What a trained trial's logged model adds beside: its policy checkpoint and config (1.5 MB for
the CPU bases' default flow policy with its LoRA; the GPU bases' wider networks more)."""
SLACK_BYTES = 64 * 2**20
"""Free space wanted beyond the trials' own: the store's journal and indices, the reports and
their plots."""
MiB = 2**20


def writable_folder(flag: str, path: Path, what: str) -> Path:
    """The folder `path` is, or the nearest existing one above it where it would be created,
    checked to be a folder this process may write into; a BadInput naming `flag` otherwise."""
    path = Path(path).absolute()
    existing = next(p for p in (path, *path.parents) if p.exists() or p.is_symlink())
    if not existing.is_dir():
        raise BadInput(
            flag, "", f"{what} {str(path)!r} cannot be a folder: {str(existing)!r} is a file",
            "point it at a folder, or move the file",
        )  # fmt: skip
    if not os.access(existing, os.W_OK | os.X_OK):
        raise BadInput(
            flag, "", f"{what} {str(path)!r} cannot be written: {str(existing)!r} is read-only",
            "make it writable, or point it at another folder",
        )  # fmt: skip
    return existing


def check_free(flag: str, folder: Path, need: int, what: str) -> None:
    """A BadInput naming `flag` when the file system of `folder` has less than `need` bytes
    free (a full disk mid-run would leave the run half logged)."""
    free = shutil.disk_usage(folder).free
    if free < need:
        raise BadInput(
            flag, "", f"{free / MiB:,.0f} MiB free at {str(folder)!r}, and {what} need about "
            f"{need / MiB:,.0f} MiB", "free some space, or point it at another disk",
        )  # fmt: skip


def _check_store(uri: str, trials: int, models: int) -> None:
    """A SQLite store's file and folder writable (SQLite writes its journal beside the file), a
    file store's folder writable, and the artifacts' folder writable with room for the trials'."""
    db = sqlite_path(uri)
    if db is not None:
        if db.exists() and not db.is_file():
            raise BadInput("--tracking-uri", "", f"{str(db)!r} is a folder, not a SQLite file",
                           "name a file in it")  # fmt: skip
        if db.exists() and not os.access(db, os.W_OK):
            raise BadInput("--tracking-uri", "", f"the store {str(db)!r} is read-only",
                           "make it writable, or use another store")  # fmt: skip
        writable_folder("--tracking-uri", db.parent, "the store's folder")
    if uri.startswith("file://"):  # MLflow's file store: a folder of folders
        writable_folder("--tracking-uri", Path(uri.removeprefix("file://")), "the store's folder")
    root = artifact_root(uri)
    if root is not None:  # None: a server, which stores its own
        folder = writable_folder("--tracking-uri", root, "the artifact folder")
        need = SLACK_BYTES + trials * TRIAL_BYTES + models * MODEL_BYTES
        check_free("--tracking-uri", folder, need, f"the artifacts of {trials:,} trials")


def preflight(uri: str, reports: Iterable[Path], trials: int, models: int = 0) -> None:
    """Checks, writing nothing, that a run of up to `trials` trials, `models` of which log a
    trained policy, can write its store (a checked, reachable tracking URI:
    tracking.check_uri) and its `reports` folders."""
    _check_store(uri, trials, models)
    for report in reports:
        folder = writable_folder("--reports-dir", report, "the reports folder")
        check_free("--reports-dir", folder, SLACK_BYTES, "the reports")


def folder(text: str) -> Path:
    """A folder flag's value (argparse type); an empty one is refused, not taken for the working
    directory, which Path("") is."""
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty; name a folder, or leave the flag out")
    return Path(text)


def add_reports_dir(parser) -> None:
    """`--reports-dir` on an argparse parser of a command that writes reports."""
    parser.add_argument(
        "--reports-dir", type=folder, default=Path("reports"), help="default: reports/"
    )
