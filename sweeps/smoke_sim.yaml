# The sim smoke path: two of the smallest sim trials through the full orchestrator.
description: Sim smoke - two tiny ACA trials (10 train steps, 8 episodes per region).
base: franka_debug
axes:
  K: [1, 2]
