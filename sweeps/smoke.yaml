# The engine's smoke path: surrogate trials through the full orchestrator (Ray, MLflow, report)
# in seconds on a CPU. `make smoke` runs it; the end-to-end tests use it.
description: Surrogate smoke sweep - two budgets, a K axis, anchors alone and ACA, two seeds.
base: surrogate
axes:
  N: [40, 80]
  K: [2, 4, 8]
  method: [anchor, aca]
seeds: 2
