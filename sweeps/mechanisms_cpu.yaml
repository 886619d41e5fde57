# The mechanism map at CPU size (the 2-core machine; docs/mechanisms.md): the
# positive control (condition-local retrieval in its pooling window on demonstrations whose
# uncorrected 12 mm grasp offset decides success at a 1 cm tolerance, on an arm whose position
# frame is off by 0.05 rad, which the operator corrects by sight and retrieval copies from
# neighbouring conditions) on a fine K grid at three budgets, with ACA beside it, and in the same
# run its controls: the calibrated arm (no locality cost: K* collapses to one anchor), no
# pooling (bandwidth 0), the leave-one-out bandwidth, no offset, and the flow policy on the same
# demonstrations, alone, with operator practice and with the paper's fixed-step recipe; and the
# obstacle task, where averaging repeats costs. K = 0 is the diverse baseline; K = N on
# `spread` is N distinct anchors once each.
description: Mechanism map, CPU-sized - the knn positive control on a miscalibrated arm (fine K grid, N in {12, 24, 48}) and its controls, the flow policy with practice and fixed steps, and the obstacle task.
base: knn_positive_cpu
set:
  method: anchor
  layout: spread
  difficulty.calibration_yaw: 0.05
grids:
  # The positive control: bandwidth 0.06, 12 mm grasp offset, scored at 1 cm, 0.05 rad frame yaw.
  - zip:
      - N: [12, 12, 12, 12, 12, 12, 12, 24, 24, 24, 24, 24, 24, 24, 24, 48, 48, 48, 48, 48, 48, 48, 48, 48]
        K: [0, 1, 2, 3, 4, 6, 12, 0, 1, 2, 4, 6, 8, 12, 24, 0, 1, 2, 4, 6, 8, 12, 16, 48]
    seeds: 4
  # ACA on the positive control (its N = 12 anchor rows above are the pilot whose fit predicts K*).
  - set: {method: aca}
    axes: {N: [12, 24, 48], K: [1, 2, 4, 8]}
  # The same without the calibration error: retrieval re-anchors on the object, so its error
  # hardly grows away from the data and one anchor's averaged repeats serve the whole workspace.
  - set: {difficulty.calibration_yaw: 0.0}
    zip: [{N: [12, 12, 12, 12, 12, 24, 24, 24, 24, 24, 24, 48, 48, 48, 48, 48, 48], K: [0, 1, 2, 4, 12, 0, 1, 2, 4, 8, 24, 0, 1, 2, 4, 8, 48]}]
  # The flow policy on the positive control's demonstrations, then with practice (operators
  # twice as consistent on a second attempt) and with 1,500 steps whatever N (200 epochs at
  # N = 12, 100 at N = 24); two seeds each.
  - set: {policy.kind: flow, policy.bandwidth: auto}
    zip: [&flow {N: [12, 12, 12, 24, 24, 24], K: [0, 2, 4, 0, 2, 6]}]
    seeds: 2
  - set: {policy.kind: flow, policy.bandwidth: auto, difficulty.practice: 1.0}
    zip: [*flow]
    seeds: 2
  - set: {policy.kind: flow, policy.bandwidth: auto, train.stage1_steps: 1500}
    zip: [*flow]
    seeds: 2
  # Controls: no pooling, the leave-one-out bandwidth, no offset; two seeds each.
  - set: {policy.bandwidth: 0.0}
    zip: [&coarse {N: [12, 12, 12, 12, 24, 24, 24, 24, 48, 48, 48, 48], K: [0, 1, 4, 12, 0, 1, 6, 24, 0, 2, 6, 48]}]
    seeds: 2
  - set: {policy.bandwidth: auto}
    zip: [*coarse]
    seeds: 2
  - set: {difficulty.grasp_offset: 0.0}
    zip: [*coarse]
    seeds: 2
  # The obstacle (task stack_wall): a post across the transit, which every demonstration goes
  # round on a side drawn for it. Averaging an anchor's repeats takes the straight route between
  # them into the post: density's cost under demonstrations of two strategies. No offset, no
  # calibration error, scored at the task's 2 cm; the same without pooling (bandwidth 0) and
  # with the flow policy.
  - set: {task: stack_wall, difficulty.grasp_offset: 0.0, difficulty.calibration_yaw: 0.0, eval.success_radius: 0.02}
    zip: [&wallgrid {N: [12, 12, 12, 12, 24, 24, 24, 24], K: [0, 1, 4, 12, 0, 2, 6, 24]}]
    seeds: 2
  - set: {task: stack_wall, difficulty.grasp_offset: 0.0, difficulty.calibration_yaw: 0.0, eval.success_radius: 0.02, policy.bandwidth: 0.0}
    zip: [*wallgrid]
    seeds: 2
  - set: {task: stack_wall, difficulty.grasp_offset: 0.0, difficulty.calibration_yaw: 0.0, eval.success_radius: 0.02, policy.kind: flow, policy.bandwidth: auto}
    zip: [{N: [24, 24, 24], K: [0, 2, 6]}]
    seeds: 2
seeds: 3
