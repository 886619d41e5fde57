name: replay_pilot
description: Stage-2 replay on/off
base: franka_stack_cpu
set:
  method: aca
  layout: center_rect
  N: 50
axes:
  K: [2, 6]
  train.stage2_replay: [false, true]
seeds: 1
