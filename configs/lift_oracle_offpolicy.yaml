# Stable-Baselines3's SAC on Panda Lift with the scripted rule oracle as teacher: the teacher,
# schedule and rules of configs/lift_oracle.yaml, an off-policy learner with a replay buffer
# (README, "An off-policy learner in lafite train"). Needs pip install "lafite[sb3]".
task: lift
env:
  num_envs: 16
  workers: auto
  success_reward: 100.0
feedback:
  source: rule_oracle
  weight: 1.0
  reference: since_last_verdict
  schedule: {name: every_k, k: 4}
  rules: {move: 0.02}
train:
  total_steps: 200000
  seed: 0
  learner: sac
  options:
    learning_starts: 5000
    batch_size: 128
    train_freq: 1             # every vector step (16 env steps) ...
    gradient_steps: 8         # ... 8 gradient steps: 0.5 per env step
    policy_kwargs: {net_arch: [256, 256]}
    critic_anchor: true       # the critics also see the reference state (README): 90%+ by 100k
    log_every: 4096
    checkpoint_every: 20480       # every 5th row
eval:
  episodes: 100
