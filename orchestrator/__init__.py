"""orchestrator/: sweep files -> validated specs -> trial ids -> cohorts -> Ray -> MLflow -> reports.

Entry point: `python -m orchestrator sweep sweeps/default.yaml` (see `orchestrator.cli`).
"""
