# The experiments of docs/architecture.md, anchor count: the inverted U in K and K* per budget.
# Stage 1 only ('anchor': all N demonstrations on the K anchors) isolates the coverage-density
# trade-off the bound speaks about; K = 0 is the diverse baseline, reported beside K*.
description: Anchor count - K in 0..12, N in {50, 100, 150}, center_rect, Stage 1 only.
base: franka_stack
set:
  method: anchor
  layout: center_rect
axes:
  N: [50, 100, 150]
  K: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
seeds: 3
