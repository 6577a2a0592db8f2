# PPO on Panda Lift with you at the keyboard as teacher: the same task, envs, schedule, scene text and logging as the LLM and oracle configs.
# Keys: g good, b bad, space skip, p pause, q quit (checkpoint, then stop). One question at a time.
# Before the verdict key, say where the gripper should go next (as seen in robosuite's front view): the arrow keys
# (up, down, your left, your right), n / f (nearer to you / farther), o / c (open / close the fingers).
# You answer 200 of the ~50,000 queries every_k k=4 schedules, spread over the run; a feedback model learns your
# verdicts and directions and answers the others (docs/teachers.md, "A few answers", "Corrective advice"). The run
# says the number and the time before it starts: at 3-10 s an answer, 10-33 min of your time, on top of the run's ~10 minutes
# of training.
# Your directions are what teach: with the oracle in your place, 200 verdicts alone reach 9.7% and verdicts with
# directions 100% (86.3% with a fifth of the directions wrong) (benchmarks/advice.py, arms verdicts_200,
# loss_200_w03_s05 and noisy_loss_200_w03_s05; docs/results.md, "Corrective advice").
task: lift
env:
  num_envs: 32
  workers: auto
  success_reward: 100.0
  # horizon: unset, the task's own (100; 200 for pick_place_can and nut_assembly_square)
feedback:
  source: keyboard_human
  weight: 1.0
  reference: since_last_verdict   # anchored: the paper's since_last_query can be farmed (README, "How it works")
  schedule: {name: every_k, k: 4}    # when a query exists; the model decides which go to you
  model: {name: ensemble, budget: 200, choose: disagreement}   # the model learns your verdicts and directions
  advice: loss                  # your directions pull the policy's actions (PPO's advice pass, annealed to 0)
  advice_weight: 0.3            # = benchmarks/advice.py arm loss_200_w03_s05 (chosen on seed 3; 0.1 reached 61.3%)
  advice_step: 0.5              # the corrected action's step along your direction (chosen on seed 3; 0.2 reached 83.7%)
  rules: {move: 0.02}           # the rules the scene text states (and the oracle judges by, in a person's place)
  sources:
    keyboard_human: {timeout_s: 30.0, envs: all, max_per_step: 1, keys: {good: g, bad: b, skip: " "}}
train:
  total_steps: 200000
  seed: 0
  rsl_rl:
    num_steps_per_env: 32
    save_interval: 50
eval:
  episodes: 100
