# PPO on Panda Lift taught with 1,000 answers of the rule oracle (2% of the ~50,000 that every_k k=4 asks):
# a feedback model (an ensemble of small MLPs) learns the oracle's verdicts online, the oracle is asked where the
# ensemble disagrees most, and the model answers every other scheduled query (docs/teachers.md, "A few answers").
# Apart from feedback.model this is configs/lift_oracle.yaml.
task: lift
env:
  num_envs: 32
  workers: auto
  success_reward: 100.0
feedback:
  source: rule_oracle
  weight: 1.0
  reference: since_last_verdict
  schedule: {name: every_k, k: 4}    # when a query exists; the model decides which go to the teacher
  rules: {move: 0.02}
  model: {name: ensemble, budget: 1000, choose: disagreement}
train:
  total_steps: 200000
  seed: 0
  rsl_rl:
    num_steps_per_env: 32
    save_interval: 50
eval:
  episodes: 100
