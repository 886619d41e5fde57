# Mining x residual at CPU size, for studies/paper_cpu.yaml: N = 25, K = 6 (anchor and aca are
# trials of the other CPU-sized sweeps too). The random-probes-with-full-fine-tune corner has no
# method of its own.
name: ablation_cpu
description: Ablation, CPU-sized - mining x residual at N = 25, K = 6.
base: franka_stack_cpu
set:
  N: 25
  K: 6
  layout: center_rect
axes:
  method: [anchor, aca, aca_random, aca_fullft]
seeds: 2
