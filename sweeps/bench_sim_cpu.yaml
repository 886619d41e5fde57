# The fixed sweep of `python -m bench.bench_sweep --kind sim` on a CPU: two CPU cohorts (capacity
# 4) at the CPU-sized settings of `make sweep`.
description: Sweep benchmark, sim on CPU - ACA at N = 50, 4 K x 2 seeds.
base: franka_stack_cpu
set:
  method: aca
  N: 50
axes:
  K: [2, 4, 6, 8]
seeds: 2
