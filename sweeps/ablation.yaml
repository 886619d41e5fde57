# The experiments of docs/architecture.md, ablation: mining (top-k deviation vs random probes) x Stage 2 (residual vs full
# fine-tune). The random-probes-with-full-fine-tune corner has no method of its own; 'anchor'
# (no Stage 2 at all) is the reference row.
description: Ablation - mining x residual at N = 100, K = 6.
base: franka_stack
set:
  N: 100
  K: 6
  layout: center_rect
axes:
  method: [anchor, aca, aca_random, aca_fullft]
seeds: 3
