# The fixed sweep of `python -m bench.bench_sweep --kind surrogate`.
description: Sweep benchmark, surrogate - 2 budgets x 8 K x 2 methods x 4 seeds.
base: surrogate
axes:
  N: [50, 100]
  K: [1, 2, 3, 4, 6, 8, 12, 16]
  method: [anchor, aca]
seeds: 4
