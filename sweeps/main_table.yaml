# The experiments of docs/architecture.md, main table: the diverse baseline against full ACA, on every task.
description: Main table - diverse vs ACA, N in {50, 100, 150}, K = 6 center_rect, every task.
base: franka_stack
set:
  layout: center_rect
axes:
  task: [stack, place, push]
  N: [50, 100, 150]
zip:
  # 'diverse' has no anchors (K = 0), so the method and K move together.
  - method: [diverse, aca]
    K: [0, 6]
seeds: 3
