# The fixed sweep of `python -m bench.bench_sweep --kind sim` on a GPU: one full cohort of 64
# trials at the DESIGN defaults.
description: Sweep benchmark, sim - ACA at 2 budgets x 8 K x 4 seeds.
base: franka_stack
set:
  method: aca
axes:
  N: [50, 100]
  K: [1, 2, 3, 4, 5, 6, 7, 8]
seeds: 4
