# The anchor budget at CPU size, for studies/paper_cpu.yaml: N = 25, K = 6, N_A at the shares of
# N the paper reports (50, 80 and 100 of 100) and ACA's default split (N_A = 18, a trial of the
# main table's). N_A = N leaves nothing for probes: Stage 1 alone ('anchor').
name: anchor_budget_cpu
description: Anchor budget, CPU-sized - N = 25, K = 6, N_A in {13, 18, 20, 25}.
base: franka_stack_cpu
set:
  N: 25
  K: 6
  layout: center_rect
zip:
  - N_A: [13, 18, 20, 25]
    method: [aca, aca, aca, anchor]
seeds: 2
