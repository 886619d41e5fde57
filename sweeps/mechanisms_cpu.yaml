# The mechanism map at CPU size (the 2-core machine, about 90 minutes; docs/mechanisms.md): the
# positive control (condition-local retrieval in its pooling window on demonstrations whose
# uncorrected 12 mm grasp offset decides success at a 1 cm tolerance) on a fine K grid at three
# budgets with its ACA pilot, and in the same run its controls: no pooling (bandwidth 0), the leave-one-out
# bandwidth, no offset, and the flow policy on the same demonstrations, alone, with operator
# practice and with the paper's fixed-step recipe. K = 0 is the diverse baseline; K = N on
# `spread` is N distinct anchors once each.
description: Mechanism map, CPU-sized - the knn positive control (fine K grid, N in {12, 24, 48}) and its controls, the flow policy with practice and fixed steps.
base: knn_positive_cpu
set:
  method: anchor
  layout: spread
grids:
  # The positive control: bandwidth 0.06, 12 mm grasp offset, scored at 1 cm.
  - zip:
      - &fine
        N: [12, 12, 12, 12, 12, 12, 12, 24, 24, 24, 24, 24, 24, 24, 24, 24, 48, 48, 48, 48, 48, 48, 48, 48, 48, 48]
        K: [0, 1, 2, 3, 4, 6, 12, 0, 1, 2, 3, 4, 6, 8, 12, 24, 0, 1, 2, 3, 4, 6, 8, 12, 16, 48]
    seeds: 4
  # The pilot: ACA on the positive control, whose teacher-forced locality fit predicts K*.
  - set: {method: aca}
    axes: {N: [12, 24, 48], K: [1, 2, 4, 8]}
  # Controls on a coarser grid: no pooling, the leave-one-out bandwidth, no offset.
  - set: {policy.bandwidth: 0.0}
    zip: [&coarse {N: [12, 12, 12, 12, 12, 24, 24, 24, 24, 24, 24, 48, 48, 48, 48, 48, 48], K: [0, 1, 2, 4, 12, 0, 1, 2, 4, 8, 24, 0, 1, 2, 4, 8, 48]}]
  - set: {policy.bandwidth: auto}
    zip: [*coarse]
  - set: {difficulty.grasp_offset: 0.0}
    zip: [*coarse]
  # The flow policy on the positive control's demonstrations, then with practice (operators
  # twice as consistent on a second attempt) and with 1,500 steps whatever N (200 epochs at
  # N = 12, about 50 at N = 48).
  - set: {policy.kind: flow, policy.bandwidth: auto}
    zip: [&flow {N: [12, 12, 12, 12, 24, 24, 24, 24, 48, 48, 48, 48], K: [0, 2, 4, 12, 0, 2, 4, 24, 0, 2, 4, 48]}]
  - set: {policy.kind: flow, policy.bandwidth: auto, difficulty.practice: 1.0}
    zip: [*flow]
  - set: {policy.kind: flow, policy.bandwidth: auto, train.stage1_steps: 1500}
    zip: [*flow]
seeds: 3
