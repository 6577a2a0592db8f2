# PPO on Panda Lift with the scripted rule oracle as teacher (the paper's settings:
# feedback every k = 4 steps, weight 1, goal reward 100, horizon 100, 200k steps).
task: lift
env:
  num_envs: 32                  # PPO tuning sweep: 91.5% on seeds 1-2 against 72.5% with 16 (docs/results.md)
  workers: auto
  success_reward: 100.0
  # horizon: unset, the task's own (100; 200 for pick_place_can and nut_assembly_square)
feedback:
  source: rule_oracle
  weight: 1.0
  reference: since_last_verdict   # anchored: the paper's since_last_query can be farmed (README, "How it works")
  schedule: {name: every_k, k: 4}
  rules: {move: 0.02}           # 2 cm of fresh progress per +1, for every teacher: the oracle judges by it,
                                # the scene text and the LLM's prompt state it (docs/teachers.md, "The oracle's thresholds")
train:
  total_steps: 200000
  seed: 0
  rsl_rl:
    num_steps_per_env: 32
    save_interval: 50
eval:
  episodes: 100
