# PPO on Panda Lift with you at the keyboard as teacher: the same task, envs, schedule, scene text and logging as the LLM and oracle configs.
# Keys: g good, b bad, space skip, p pause, q quit (checkpoint, then stop). One question at a time, about one of 4 envs.
# A budget schedule asks 200 questions over the run, more of them early (about 15 minutes of your time; the run says
# the number before it starts), not one every 4 steps of every env (every_k k=4 on 16 envs would be ~5,000).
task: lift
env:
  num_envs: 4
  workers: auto
  success_reward: 100.0
  # horizon: unset, the task's own (100; 200 for pick_place_can and nut_assembly_square)
feedback:
  source: keyboard_human
  weight: 1.0
  reference: since_last_verdict   # anchored: the paper's since_last_query can be farmed (README, "How it works")
  schedule: {name: budget, budget: 200, profile: decreasing}
  sources:
    keyboard_human: {timeout_s: 30.0, envs: [0, 1, 2, 3], max_per_step: 1, keys: {good: g, bad: b, skip: " "}}
train:
  total_steps: 20000
  seed: 0
  rsl_rl:
    num_steps_per_env: 32
    save_interval: 50
eval:
  episodes: 100
