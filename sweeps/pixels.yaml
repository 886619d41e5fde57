# State against pixels (docs/pixels.md): the same demonstrations seen as the state or as the
# front and wrist cameras at 64x64 with the robot's own state ('rgb'), the diverse baseline
# against K = 6 center_rect anchors, N in {50, 150}, Stage 1 only. GPU-sized.
description: State vs pixels - observation state / rgb 64x64, N in {50, 150}, diverse vs K = 6.
base: franka_stack
set:
  layout: center_rect
  method: anchor
  observation.image_size: 64
axes:
  N: [50, 150]
  observation.mode: [state, rgb]
  K: [0, 6]
seeds: 3
