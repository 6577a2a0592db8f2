# The rule oracle judging where the fingers close on Lift (`close_xy`, docs/results.md, "Judging
# where the fingers close"), 3 seeds, everything else the defaults of configs/lift_oracle.yaml
# (the `defaults` arm is archived in benchmarks/results/learning_lift/oracle-s<seed>).
#   lafite compare benchmarks/sweeps/close_xy_lift.yaml --out benchmarks/out/close_xy_lift \
#       --results benchmarks/results/close_xy_lift --commit
base: ../../configs/lift_oracle.yaml
seeds: [1, 2, 0]
set: {train.total_steps: 200000, eval.episodes: 100}
arms:
  # -1 for closing more than 2 cm off the cube's axis; closing without grasping never pays
  - name: close_xy0.02
    set: {feedback.sources.rule_oracle.close_xy: 0.02}
