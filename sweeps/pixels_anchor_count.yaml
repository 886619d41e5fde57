# The anchor-count curve of a pixel policy (docs/pixels.md): K in {0, ..., 12} center_rect at
# N = 50, the front and wrist cameras at 64x64 with the robot's own state ('rgb'), Stage 1 only;
# K = 0 is the diverse baseline. GPU-sized; anchor_count.yaml is the state policy's.
description: Anchor count for pixels - rgb 64x64, N = 50, K in {0, 1, 2, 4, 6, 9, 12}.
base: franka_stack
set:
  layout: center_rect
  method: anchor
  N: 50
  observation.mode: rgb
  observation.image_size: 64
axes:
  K: [0, 1, 2, 4, 6, 9, 12]
seeds: 3
