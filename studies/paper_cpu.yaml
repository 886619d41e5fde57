# Every experiment of the paper at CPU size (`make study`, the default): the stack task only,
# N in {12, 25, 50}, two seeds and 16 evaluation episodes per region (the franka_stack_cpu base),
# the CPU-sized sweeps under sweeps/study_cpu/ beside the shipped theory check and CPU regime
# map. 26 min 46 s on a 2-core CPU at commit bc4c006 (bench/README.md), most of it the regime
# map; its verdicts are low-power.
description: >-
  The paper's experiments at CPU size - stack only, N in {12, 25, 50}, two seeds, 16 evaluation
  episodes per region; the surrogate theory check and the CPU-sized regime map.
low_power: true
sweeps:
  theory_check: ../sweeps/theory_check.yaml
  main_table: ../sweeps/study_cpu/main_table.yaml
  anchor_count: ../sweeps/study_cpu/anchor_count.yaml
  layout: ../sweeps/study_cpu/layout.yaml
  anchor_budget: ../sweeps/study_cpu/anchor_budget.yaml
  ablation: ../sweeps/study_cpu/ablation.yaml
  regime_map: ../sweeps/regime_map_cpu.yaml
