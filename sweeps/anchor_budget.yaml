# The experiments of docs/architecture.md, anchor budget: how much of N goes to the anchors (the rest to probes and expansion).
description: Anchor budget - N = 100, K = 6, N_A in {50, ..., 100}.
base: franka_stack
set:
  N: 100
  K: 6
  layout: center_rect
zip:
  # N_A = 100 leaves nothing for probes, which is Stage 1 alone ('anchor'); below it, ACA splits
  # the rest N - N_A two to one between probes and boundary expansion (TrialSpec's default).
  - N_A: [50, 60, 70, 80, 90, 100]
    method: [aca, aca, aca, aca, aca, anchor]
seeds: 3
