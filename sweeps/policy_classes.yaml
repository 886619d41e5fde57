# Does K* depend on the policy class? (docs/mechanisms.md, GPU size; policy_classes_cpu.yaml is
# the same at CPU size.) The anchor-count curve of each class a team trains on few
# demonstrations (the flow-matching MLP, Diffusion Policy's U-Net, ACT's transformer, and
# condition-local retrieval as the positive control) on the positive control's demonstrations
# (an uncorrected 12 mm grasp offset scored at 1 cm) from an arm whose position frame is off by
# 0.05 rad, where pooling across conditions costs, and, as its control, the same on the
# calibrated arm; N in {50, 100}, three seeds, 200 evaluation episodes per region. K = 0 is the
# diverse baseline; K = N on `spread` is N distinct anchors once each.
description: Policy classes, GPU-sized - the anchor-count curve of flow, diffusion, act and knn on the miscalibrated arm and on the calibrated one, N in {50, 100}.
base: franka_stack
set:
  method: anchor
  layout: spread
  difficulty: {grasp_offset: 0.012}
  eval: {success_radius: 0.01, heldout_demos: 16}
grids:
  - set: {difficulty.calibration_yaw: 0.05, policy: {kind: knn, bandwidth: 0.06}}
    zip: [&curve {N: [50, 50, 50, 50, 50, 50, 50, 100, 100, 100, 100, 100, 100, 100], K: [0, 1, 2, 4, 8, 16, 50, 0, 1, 2, 4, 8, 16, 100]}]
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
