# The experiments of docs/architecture.md, layout: where the K anchors sit, at a fixed budget.
description: Layout - N = 100, K = 6, ACA, four anchor layouts.
base: franka_stack
set:
  method: aca
  N: 100
  K: 6
axes:
  layout: [center_rect, center_circle, top_left, spread]
seeds: 3
