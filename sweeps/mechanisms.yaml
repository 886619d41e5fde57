# The mechanism map at GPU size (docs/mechanisms.md): mechanisms_cpu.yaml's grids (the positive
# control on an arm with a 0.05 rad calibration yaw, the calibrated arm as its control) at the paper's
# budgets N in {50, 100, 150}, five seeds for the positive control, 200 evaluation episodes per
# region (the GPU default), and the flow policy's rows on the same demonstrations, with its
# locality knob (Fourier features) at two scales, and the obstacle task; every trial logs its
# memorisation index.
description: Mechanism map, GPU-sized - the knn positive control (fine K grid, N in {50, 100, 150}) and its controls, the flow policy with practice and fixed steps, and the obstacle task.
base: franka_stack
set:
  method: anchor
  layout: spread
  policy: {kind: knn, bandwidth: 0.06}
  difficulty: {grasp_offset: 0.012, calibration_yaw: 0.05}
  eval: {success_radius: 0.01, heldout_demos: 16}
grids:
  - zip:
      - &fine
        N: [50, 50, 50, 50, 50, 50, 50, 50, 50, 100, 100, 100, 100, 100, 100, 100, 100, 100, 100, 150, 150, 150, 150, 150, 150, 150, 150, 150, 150]
        K: [0, 1, 2, 3, 4, 6, 8, 16, 50, 0, 1, 2, 3, 4, 6, 8, 12, 24, 100, 0, 1, 2, 3, 4, 6, 8, 12, 24, 150]
    seeds: 5
  # ACA beside the anchors (the N = 50 anchor rows above are the pilot whose fit predicts K*).
  - set: {method: aca}
    axes: {N: [50, 100, 150], K: [1, 2, 4, 8, 16]}
  - set: {policy.bandwidth: 0.0}
    zip: [&coarse {N: [50, 50, 50, 50, 50, 50, 100, 100, 100, 100, 100, 100, 150, 150, 150, 150, 150, 150], K: [0, 1, 2, 4, 8, 50, 0, 1, 2, 4, 8, 100, 0, 1, 2, 4, 8, 150]}]
  - set: {policy.bandwidth: auto}
    zip: [*coarse]
  # The calibrated arm: the same without the locality cost.
  - set: {difficulty.calibration_yaw: 0.0}
    zip: [*coarse]
  - set: {difficulty.grasp_offset: 0.0}
    zip: [*coarse]
  - set: {policy.kind: flow, policy.bandwidth: auto}
    zip: [*coarse]
  - set: {policy.kind: flow, policy.bandwidth: auto, difficulty.practice: 1.0}
    zip: [*coarse]
  # The flow policy made local: random Fourier features of the object's position, two scales.
  - set: {policy.kind: flow, policy.bandwidth: auto}
    axes: {policy.fourier_scale: [4.0, 16.0]}
    zip: [*coarse]
  # The paper's recipe: 20k steps at batch 64 whatever N.
  - set: {policy.kind: flow, policy.bandwidth: auto, train: {stage1_steps: 20000, batch_size: 64}}
    zip: [*coarse]
  # The obstacle (task stack_wall): averaging an anchor's repeats, which went round the post on
  # both sides, runs into it; without pooling and with the flow policy beside it.
  - set: {task: stack_wall, difficulty.grasp_offset: 0.0, difficulty.calibration_yaw: 0.0, eval.success_radius: 0.02}
    zip: [*coarse]
  - set: {task: stack_wall, difficulty.grasp_offset: 0.0, difficulty.calibration_yaw: 0.0, eval.success_radius: 0.02, policy.bandwidth: 0.0}
    zip: [*coarse]
  - set: {task: stack_wall, difficulty.grasp_offset: 0.0, difficulty.calibration_yaw: 0.0, eval.success_radius: 0.02, policy.kind: flow, policy.bandwidth: auto}
    zip: [*coarse]
seeds: 3
