# `python -m bench.profile_cohort --sweep sweeps/bench_mechanism_gpu.yaml` on a GPU: 36 trials of
# the mechanism map (sweeps/mechanisms.yaml) at its evaluation size, 200 episodes per region: the
# knn positive control on the miscalibrated arm and the flow policy made local with Fourier
# features, N in {50, 100}, K in {0, 2, 8}, 3 seeds each. Two cohorts (one per policy kind).
description: Mechanism cohort benchmark - knn (bandwidth 0.06) and flow with Fourier features (scale 4), N in {50, 100}, K in {0, 2, 8}.
base: franka_stack
set:
  method: anchor
  layout: spread
  difficulty: {grasp_offset: 0.012, calibration_yaw: 0.05}
  eval: {success_radius: 0.01, heldout_demos: 16}
grids:
  - set: {policy: {kind: knn, bandwidth: 0.06}}
    axes: {N: [50, 100], K: [0, 2, 8]}
  - set: {policy: {kind: flow, fourier_scale: 4.0}}
    axes: {N: [50, 100], K: [0, 2, 8]}
seeds: 3
