name: base_pilot
description: pilot of the pretrained base
base: franka_stack_cpu
set:
  method: anchor
  layout: center_rect
  N: 25
  pretrain.demos: 200
axes:
  K: [0, 2, 6]
zip:
  - pretrain.tcp_offset: [0.02]
seeds: 2
