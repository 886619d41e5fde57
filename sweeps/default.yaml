# What `make sweep` runs: the anchor-count study at CPU size (the 2-core machine), K* for two
# budgets. Stage 1 only (method anchor; K = 0 is the diverse baseline), the default training,
# 16 evaluation episodes per region, two seeds; 129-188 s there at commit 681f5d9 (bench/README.md;
# limit: 15 minutes).
description: Default - K in {0, 1, 2, 4, 6, 12} at N in {12, 24}, Stage 1 only, CPU-sized.
base: franka_stack_cpu
set:
  method: anchor
  layout: center_rect
axes:
  N: [12, 24]
  K: [0, 1, 2, 4, 6, 12]
seeds: 2
