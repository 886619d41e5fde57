"""The sweep engine every job shares: a sweep file (`sweepfile`, on a named base of `bases`)
expanded into trial specs, grouped into cohorts (`cohorts`) and run on Ray (`cluster`,
`dispatch`) exactly once (`ledger`, `driver`), logged to MLflow (`tracking`, `artifacts`) and
reported (`report`, `progress`); `sweep` runs one invocation, `preflight` and `faults` guard it,
`errors` holds the one bad-input error. `plan` turns a sweep's report into an allocation for the
real robot.

It imports neither orchestrator.study nor orchestrator.search (tests/test_imports.py).
"""
