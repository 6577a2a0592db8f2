# PPO tuning on Lift with the rule oracle (2 cm threshold), on the two seeds where the defaults
# were weakest (74% and 71% evaluation success). Every arm changes Lafite's defaults (fixed
# learning rate 3e-4, 16 envs x 32 steps, 5 epochs x 4 minibatches, entropy 0.005, action std
# 1.0) in one place; the `default` arm is archived in benchmarks/results/learning_lift_envs16/oracle-s<seed>.
#   lafite compare benchmarks/sweeps/tuning_lift.yaml --out benchmarks/out/tuning_lift \
#       --results benchmarks/results/tuning_lift --commit
# (An earlier sweep with the 5 mm threshold is archived in benchmarks/results/tuning_lift_move5mm.)
base: ../../configs/lift_oracle.yaml
seeds: [1, 2]
# its runs used the 16 envs that were the default then (the shipped configs have 32 since this sweep)
set: {train.total_steps: 200000, eval.episodes: 100, env.num_envs: 16}
arms:
  # the issue's one-seed probe: adaptive schedule from 1e-3, 16 envs x 24 steps
  - name: adaptive_lr1e-3_n24
    set:
      train.rsl_rl.num_steps_per_env: 24
      train.rsl_rl.algorithm.learning_rate: 1.0e-3
      train.rsl_rl.algorithm.schedule: adaptive
  - name: lr1e-3
    set: {train.rsl_rl.algorithm.learning_rate: 1.0e-3}
  - name: std0.5
    set: {train.rsl_rl.actor.distribution_cfg.init_std: 0.5}
  # session 8: the knobs the first arms left untried
  - name: ent0.01
    set: {train.rsl_rl.algorithm.entropy_coef: 0.01}
  - name: envs32
    set: {env.num_envs: 32}
  - name: epochs10
    set: {train.rsl_rl.algorithm.num_learning_epochs: 10}
