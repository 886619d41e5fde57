# The regime map's post-training half (docs/regimes.md): every trial's Stage 1 fine-tunes a base
# pretrained on 200 diverse demonstrations from a source robot whose TCP calibration is 2 cm off
# along x, against training from scratch, for the plain expert and 1 cm perception noise.
# GPU-sized: 8 K x 3 N x 4 regimes x 3 seeds = 288 trials and two bases (one per difficulty).
description: Regime map, pretrained base on/off - K x N x (plain, 1 cm perception noise), Stage 1 only.
base: franka_stack
set:
  method: anchor
  layout: center_rect
  pretrain.tcp_offset: 0.02
axes:
  N: [25, 50, 100]
  K: [0, 1, 2, 4, 6, 9, 12, 16]
zip:
  - pretrain.demos: [0, 200, 0, 200]
    difficulty.obs_noise: [0.0, 0.0, 0.01, 0.01]
seeds: 3
