# Every experiment of the paper at GPU size (`make study STUDY=paper`): the shipped sweeps, every
# task, three seeds, 200 evaluation episodes per region on a GPU. Hours of GPU time; reruns
# resume. Trials two sweeps share run once.
description: >-
  The paper's experiments at GPU size - Table 1 on every task, the anchor count, layout,
  anchor budget and ablation at N up to 150, the surrogate theory check and the regime map;
  three seeds each.
sweeps:
  theory_check: ../sweeps/theory_check.yaml
  main_table: ../sweeps/main_table.yaml
  anchor_count: ../sweeps/anchor_count.yaml
  layout: ../sweeps/layout.yaml
  anchor_budget: ../sweeps/anchor_budget.yaml
  ablation: ../sweeps/ablation.yaml
  regime_map: ../sweeps/regime_map.yaml
