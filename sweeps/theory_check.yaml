# The experiments of docs/architecture.md, theory check on the analytic surrogate: K* per budget against
# (L^2 N / sigma^2)^(d / (d + 2)), for d in {1, 2, 3}. 'spread' keeps the fill distance near its
# K^(-1/d) rate, as the bound assumes; Stage 1 only, as in the bound. sigma = 0.3 puts K* inside
# the K grid at every d (at sigma = 1 the noise term wins and K* sits at 1-2); err_max is the
# metric the bound speaks about, and the report gives K* on it beside S_mean.
description: Theory check - surrogate K* against (L^2 N / sigma^2)^(d/(d+2)), d in {1, 2, 3}.
base: surrogate
set:
  method: anchor
  layout: spread
  sigma: 0.3
  surrogate.L: 1.0
axes:
  d: [1, 2, 3]
  N: [50, 100, 200, 400]
  K: [1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48]
seeds: 4
