# State against pixels at CPU size (the 2-core machine, about 20 minutes): the same demonstrations
# seen as the state or as two 16x16 cameras with the robot's own state ('rgb'), diverse (K = 0)
# against K = 4 anchors at N = 20, Stage 1 only. The GPU-sized table is pixels.yaml.
description: State vs pixels, CPU-sized - observation state / rgb 16x16, N = 20, K in {0, 4}, Stage 1.
base: franka_stack_cpu
set:
  method: anchor
  N: 20
  observation.image_size: 16
  train.stage1_epochs: 60
  eval.episodes_per_region: 8
axes:
  observation.mode: [state, rgb]
  K: [0, 4]
seeds: 1
