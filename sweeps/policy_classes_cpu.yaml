# Does K* depend on the policy class? (docs/mechanisms.md, CPU size.) The anchor-count curve of
# each class a team trains on few demonstrations (the flow-matching MLP, Diffusion Policy's U-Net,
# ACT's transformer, and condition-local retrieval as the positive control) on the positive
# control's demonstrations (an uncorrected 12 mm grasp offset scored at 1 cm) from an arm whose
# position frame is off by 0.05 rad, where pooling across conditions costs, and, as its
# control, the same on the calibrated arm. K = 0 is the diverse baseline; K = N on `spread` is N
# distinct anchors once each.
# Cost: about 20 hours of the 2-core CPU by the engine's cost model, nearly all of it the diffusion
# and act trials (a training step of each costs 10 to 20 times the flow MLP's on a CPU); on a GPU,
# policy_classes.yaml is the same question at the paper's budgets.
description: Policy classes, CPU-sized - the anchor-count curve of flow, diffusion, act and knn on the miscalibrated arm and on the calibrated one, N in {12, 24}.
base: knn_positive_cpu
set:
  method: anchor
  layout: spread
grids:
  - set: {difficulty.calibration_yaw: 0.05, policy: {kind: knn, bandwidth: 0.06}}
    zip: [&curve {N: [12, 12, 12, 12, 12, 24, 24, 24, 24, 24, 24], K: [0, 1, 2, 4, 12, 0, 1, 2, 4, 8, 24]}]
  - set: {difficulty.calibration_yaw: 0.05, policy: {kind: flow, bandwidth: auto}}
    zip: [*curve]
  - set: {difficulty.calibration_yaw: 0.05, policy: {kind: diffusion, bandwidth: auto}}
    zip: [*curve]
  - set: {difficulty.calibration_yaw: 0.05, policy: {kind: act, bandwidth: auto}}
    zip: [*curve]
  # The control: the calibrated arm, where pooling costs retrieval nothing.
  - set: {difficulty.calibration_yaw: 0.0, policy: {kind: knn, bandwidth: 0.06}}
    zip: [*curve]
  - set: {difficulty.calibration_yaw: 0.0, policy: {kind: flow, bandwidth: auto}}
    zip: [*curve]
  - set: {difficulty.calibration_yaw: 0.0, policy: {kind: diffusion, bandwidth: auto}}
    zip: [*curve]
  - set: {difficulty.calibration_yaw: 0.0, policy: {kind: act, bandwidth: auto}}
    zip: [*curve]
seeds: 3
