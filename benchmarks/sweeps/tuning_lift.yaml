# PPO tuning on Lift with the rule oracle (issue: headline results). Every arm changes Lafite's
# defaults (fixed learning rate 3e-4, 16 envs x 32 steps, entropy 0.005) in one place; the
# `default` arm is archived separately in benchmarks/results/learning_lift/oracle-s<seed>.
#   lafite compare benchmarks/sweeps/tuning_lift.yaml --out benchmarks/out/tuning_lift \
#       --results benchmarks/results/tuning_lift --commit
base: ../../configs/lift_oracle.yaml
seeds: [1, 2, 0]   # seed 1 first: the default reached 0% on it
set: {train.total_steps: 200000, eval.episodes: 100}
arms:
  # an earlier one-seed probe (96% on Lift, unseeded worlds): adaptive schedule from 1e-3, 16 envs x 24 steps
  - name: adaptive_lr1e-3_n24
    set:
      train.rsl_rl.num_steps_per_env: 24
      train.rsl_rl.algorithm.learning_rate: 1.0e-3
      train.rsl_rl.algorithm.schedule: adaptive
  - name: entropy0.02
    set: {train.rsl_rl.algorithm.entropy_coef: 0.02}
