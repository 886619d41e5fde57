# The fixed sweep of `python -m bench.bench_sweep --kind sim` on a GPU: one full cohort of 64
# trials at the default training. Evaluation is 20 episodes per region (not 200) so that
# the naive path (every episode alone) takes minutes, not hours; both paths run the same trials.
description: Sweep benchmark, sim - ACA at 2 budgets x 8 K x 4 seeds, 20 episodes per region.
base: franka_stack
set:
  method: aca
  eval:
    episodes_per_region: 20
axes:
  N: [50, 100]
  K: [1, 2, 3, 4, 5, 6, 7, 8]
seeds: 4
