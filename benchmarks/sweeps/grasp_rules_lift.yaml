# The rule oracle's grasp rules on Lift (docs/results.md, "Events that pay once" and "Judging
# where the fingers close"), seeds 1 and 2 first (the defaults' weakest: 74% and 71%), then 0;
# everything else the defaults of configs/lift_oracle.yaml (the defaults arm is archived in
# benchmarks/results/learning_lift_envs16/oracle-s<seed>).
#   lafite compare benchmarks/sweeps/grasp_rules_lift.yaml --out benchmarks/out/grasp_rules_lift \
#       --results benchmarks/results/grasp_rules_lift --commit
base: ../../configs/lift_oracle.yaml
seeds: [1, 2, 0]
# its runs used the 16 envs that were the default then (the shipped configs have 32 since the
# PPO tuning sweep)
set: {train.total_steps: 200000, eval.episodes: 100, env.num_envs: 16}
arms:
  # each good event (grasp, close at the cube, release) pays once per episode
  - name: events_once
    set: {feedback.sources.rule_oracle.events_once: true}
  # -1 for closing the fingers more than 2 cm off the cube's axis (no events_once)
  - name: close_xy0.02
    set: {feedback.sources.rule_oracle.close_xy: 0.02}
