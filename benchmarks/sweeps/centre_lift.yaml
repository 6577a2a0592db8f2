# The rule oracle judging centring inside `near` with a finer threshold (`near_move`, off by
# default; docs/teachers.md, "The oracle's thresholds"; not run yet), seeds 1 and 2 first (the defaults' weakest:
# 74% and 71% with 16 envs), then 0; everything else the defaults of configs/lift_oracle.yaml (32
# envs; the defaults arm is archived in benchmarks/results/learning_lift/oracle-s<seed>).
#   lafite compare benchmarks/sweeps/centre_lift.yaml --out benchmarks/out/centre_lift \
#       --results benchmarks/results/grasp_rules_lift --commit
base: ../../configs/lift_oracle.yaml
seeds: [1, 2, 0]
set: {train.total_steps: 200000, eval.episodes: 100}
arms:
  - name: near_move0.005
    set: {feedback.sources.rule_oracle.near_move: 0.005}
