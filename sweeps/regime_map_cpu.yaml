# The regime map at CPU size (the 2-core machine: 28 min 11 s at commit ca3a506,
# bench/README.md): the plain expert against perception noise at two levels, N in {25, 50};
# Stage 1 anchors at K in {2, 6} against the diverse baseline (K = 0), and ACA at the same K as
# the pilot whose teacher-forced locality fit predicts K* (docs/regimes.md). The GPU-sized map
# is regime_map.yaml.
description: Regime map, CPU-sized - K in {0, 2, 6} x N in {25, 50} x perception noise {0, 1, 2 cm}, anchor and ACA.
base: franka_stack_cpu
set:
  layout: center_rect
axes:
  N: [25, 50]
  difficulty.obs_noise: [0.0, 0.01, 0.02]
zip:
  - method: [anchor, anchor, anchor, aca, aca]
    K: [0, 2, 6, 2, 6]
seeds: 2
