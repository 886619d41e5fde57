# State against pixels at CPU size (the 2-core machine: 37 minutes with --cohort-size 1 at
# commit cc5f303, bench/README.md):
# the same demonstrations seen as the state or as both cameras at 32x32 with the robot's own
# state ('rgb'), diverse (K = 0) against K = 6 anchors at N = 25, Stage 1 at the default 200
# epochs. The GPU-sized table is pixels.yaml.
description: State vs pixels, CPU-sized - observation state / rgb 32x32, N = 25, K in {0, 6}, Stage 1.
base: franka_stack_cpu
set:
  method: anchor
  N: 25
  observation.image_size: 32
axes:
  observation.mode: [state, rgb]
  K: [0, 6]
seeds: 1
