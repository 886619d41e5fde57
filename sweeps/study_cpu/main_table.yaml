# Table 1 at CPU size, for studies/paper_cpu.yaml: the diverse baseline against full ACA on the
# stack task, at budgets a 2-core CPU affords. N = 25 and 50 with ACA (K = 6) are trials of
# regime_map_cpu.yaml too, so the study runs them once.
name: main_table_cpu
description: Main table, CPU-sized - diverse vs ACA (K = 6 center_rect) on stack, N in {12, 25, 50}.
base: franka_stack_cpu
set:
  layout: center_rect
axes:
  N: [12, 25, 50]
zip:
  - method: [diverse, aca]
    K: [0, 6]
seeds: 2
