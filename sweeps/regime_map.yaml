# The regime map (docs/regimes.md): where the coverage-density trade-off flips. Every source of
# difficulty at two or three levels, one at a time against the plain expert, crossed with the
# anchor count and the budget; Stage 1 only (method anchor; K = 0 is the diverse baseline), so
# the K axis is the trade-off alone. GPU-sized: 8 K x 3 N x 10 regimes x 3 seeds = 720 trials,
# plus the pretrained-base regimes in regime_map_base.yaml.
description: Regime map - K x N x difficulty (strategies, operators, pauses, perception), Stage 1 only.
base: franka_stack
set:
  method: anchor
  layout: center_rect
axes:
  N: [25, 50, 100]
  K: [0, 1, 2, 4, 6, 9, 12, 16]
zip:
  - difficulty.modes:           [1, 2, 2, 1, 1, 1, 1, 1, 1, 1]
    difficulty.mode_separation: [0.06, 0.06, 0.12, 0.06, 0.06, 0.06, 0.06, 0.06, 0.06, 0.06]
    difficulty.operator_noise:  [0.0, 0.0, 0.0, 0.01, 0.02, 0.0, 0.0, 0.0, 0.0, 0.01]
    difficulty.operators:       [1, 1, 1, 4, 4, 1, 1, 1, 1, 4]
    difficulty.pause_prob:      [0.0, 0.0, 0.0, 0.0, 0.0, 0.3, 0.6, 0.0, 0.0, 0.3]
    difficulty.obs_noise:       [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.01]
seeds: 3
