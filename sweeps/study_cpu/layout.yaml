# Anchor layouts at CPU size, for studies/paper_cpu.yaml: ACA at N = 25, K = 6 (center_rect is a
# trial of main_table and regime_map_cpu too). The diverse baseline is the main table's.
name: layout_cpu
description: Layout, CPU-sized - ACA at N = 25, K = 6, four anchor layouts.
base: franka_stack_cpu
set:
  method: aca
  N: 25
  K: 6
axes:
  layout: [center_rect, center_circle, top_left, spread]
seeds: 2
