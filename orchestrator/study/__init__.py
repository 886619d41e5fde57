"""The paper study (`make study`, `python -m orchestrator study studies/paper_cpu.yaml`): every
experiment of the paper, each a sweep run through the engine, then the index beside the paper's
numbers.

One module a job (dependencies point down the list): `run` (one invocation: the sweeps in order,
the index logged by the study's parent run), `report` (the index) and `file` (study files). It
imports orchestrator.engine, never orchestrator.search (tests/test_imports.py).
"""
