"""orchestrator/: sweep files -> validated specs -> trial ids -> cohorts -> Ray -> MLflow -> reports.

Entry point: `python -m orchestrator sweep sweeps/default.yaml` (see `orchestrator.cli`, the
front door to every command). Three rooms: `engine` (the sweep engine every job shares, and the
planner that reads its reports), `study` (the paper study: its sweeps in one invocation and the
index beside the paper) and `search` (the Optuna search). Dependencies point one way: study and
search import engine, never each other, and engine imports neither (tests/test_imports.py).
"""
