# The sparse-reward baseline against the rule oracle on Lift: same seeds, same everything else.
base: lift_oracle.yaml
seeds: [0, 1, 2]
set: {train.total_steps: 200000, eval.episodes: 100}
arms:
  - {name: none, set: {feedback.source: none}}
  - {name: rule_oracle, set: {feedback.source: rule_oracle}}
parallel: 1
