"""What every benchmark records about where it ran."""

from __future__ import annotations

import json
import os
import platform
import re
import subprocess
from importlib import metadata
from pathlib import Path

import torch

RESULTS = Path(__file__).parent / "results"


def device_info(device: str) -> dict:
    """The device (GPU name or CPU model), core count, package versions and git commit."""
    name = (
        torch.cuda.get_device_name(0)
        if device.startswith("cuda")
        else platform.processor() or platform.machine()
    )
    # The GPU machine gets the working tree without .git: the caller names the commit there.
    commit = os.environ.get("ANCHORSWEEP_COMMIT", "")
    if not commit:
        try:
            commit = subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
            ).stdout.strip()
        except OSError:
            commit = "unknown"
    versions = {}
    for pkg in ("torch", "mujoco", "mujoco-warp", "warp-lang", "ray", "mlflow", "optuna"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return {
        "device": device,
        "device_name": name,
        "cpu_count": os.cpu_count(),
        "versions": versions,
        "commit": commit,
    }


def result_path(name: str, device: str) -> Path:
    """Where `write` puts benchmark `name`'s result: one file per kind of device."""
    return RESULTS / f"{name}_{'gpu' if device.startswith('cuda') else 'cpu'}.json"


def results_dir(info: dict) -> Path:
    """bench/results/<card>_<commit>/ for a device_info: the card as the folders are named
    (h100, h200; else the device name's first word after the vendor's), the short commit."""
    words = info["device_name"].lower().replace("nvidia", "").split()
    card = next(
        (w for w in words if re.fullmatch(r"[a-z]+\d+[a-z]*", w)), words[0] if words else ""
    )
    return RESULTS / f"{card or info['device']}_{info['commit'][:7] or 'unknown'}"


def write_json(path: Path, payload: dict) -> Path:
    """Writes payload whole or not at all: a run killed mid-write keeps the last complete file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    os.replace(tmp, path)
    return path


def write(name: str, device: str, payload: dict) -> Path:
    return write_json(result_path(name, device), {**device_info(device), **payload})
