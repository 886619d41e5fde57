# The GPU smoke check's rows (bench/gpu_smoke.py, `make gpu-smoke`): one tiny trial of every
# policy kind (diffusion with the unit initial noise it is published with, act with its CVAE and
# temporal ensembling),
# observation mode, method, the pretrained base and every task the shipped sweeps use, two
# seeds each so that seed 0 runs as a one-trial cohort and, with `--cohort-size 2`, in a
# two-trial one. franka_debug sizes: seconds a trial, not science.
description: GPU smoke - every policy kind, observation mode, method, the pretrained base and every task at franka_debug size.
base: franka_debug
set:
  eval: {episodes_per_region: 4}
grids:
  - set: {method: anchor}
  - set: {method: aca}
  - set: {method: aca_random}
  - set: {method: aca_fullft}
  - set: {method: anchor, policy.fourier_scale: 4.0}
  - set: {method: aca, policy: {kind: knn, bandwidth: 0.06}}
  - set: {method: aca_fullft, policy: {kind: diffusion}, decode: {noise_scale: 1.0}}
  - set: {method: aca_fullft, policy: {kind: act, act_cvae: true}, eval.temporal_ensemble: 0.01}
  - set: {method: anchor, observation: {mode: rgb, image_size: 32}}
  - set: {method: aca, observation: {mode: rgb+state, image_size: 32}}
  - set: {method: anchor, pretrain: {demos: 20, tcp_offset: 0.02, epochs: 5}}
  - set: {task: place}
  - set: {task: push}
  - set: {task: stack_wall}
seeds: 2
