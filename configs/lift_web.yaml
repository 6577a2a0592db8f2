# PPO on Panda Lift with you in a browser as teacher: the page shows each question's clip (the camera's view of the
# motion since the reference state), the same scene text an LLM gets, and your tally. Open the URL printed at start
# (http://127.0.0.1:8765/, this machine only). Keys: g good, b bad, space skip, p pause, q quit (checkpoint, then stop).
# You answer 200 of the queries every_k k=4 schedules (about 15 minutes of your time); a feedback model learns your
# verdicts and answers the others (docs/teachers.md, "A few answers"). The web teacher renders every env, so this
# config stays small (4 envs, 20k steps): configs/lift_human.yaml is the one sized for learning.
task: lift
env:
  num_envs: 4
  workers: auto
  success_reward: 100.0
  # horizon: unset, the task's own (100; 200 for pick_place_can and nut_assembly_square)
  render: {camera: frontview, width: 128, height: 128}   # the clip the page plays (web_human turns rendering on)
feedback:
  source: web_human
  weight: 1.0
  reference: since_last_verdict   # anchored: the paper's since_last_query can be farmed (README, "How it works")
  schedule: {name: every_k, k: 4}    # when a query exists; a feedback model picks the 200 you answer and answers the rest
  model: {name: ensemble, budget: 200, choose: disagreement}
  sources:
    web_human: {port: 8765, timeout_s: 30.0, envs: all, max_per_step: 1, keys: {good: g, bad: b, skip: " "}}
train:
  total_steps: 20000
  seed: 0
  rsl_rl:
    num_steps_per_env: 32
    save_interval: 50
eval:
  episodes: 100
