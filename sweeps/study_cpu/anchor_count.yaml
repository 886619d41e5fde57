# The inverted U at CPU size, for studies/paper_cpu.yaml: Stage 1 only, K = 0 the diverse
# baseline. At N = 25, K in {0, 2, 6} are trials of regime_map_cpu.yaml too.
name: anchor_count_cpu
description: Anchor count, CPU-sized - K in {0, 1, 2, 4, 6, 12} at N in {12, 25}, Stage 1 only.
base: franka_stack_cpu
set:
  method: anchor
  layout: center_rect
axes:
  N: [12, 25]
  K: [0, 1, 2, 4, 6, 12]
seeds: 2
