task: pick_place_can
env:
  num_envs: 16
  workers: auto
  physics: fast
  stagger: false
  groups: 1
  success_reward: 100.0
  horizon: 200
  control_freq: 20
  max_worker_restarts: 10
  render: {}
feedback:
  source: rule_oracle
  weight: 1.0
  reference: since_last_verdict
  schedule:
    name: every_k
    k: 4
  options: {}
  sources: {}
  rules:
    move: 0.02
  prompts: {}
  weight_schedule: {}
  credit: queried_step
  asynchronous: false
  model: {}
  advice: 'off'
  advice_weight: 0.1
  advice_step: 0.2
  check: true
  max_error_rate: 0.9
train:
  total_steps: 200000
  seed: 2
  device: cpu
  rsl_rl:
    num_steps_per_env: 32
    save_interval: 50
    obs_groups:
      actor:
      - policy
      critic:
      - policy
    actor:
      class_name: MLPModel
      hidden_dims:
      - 256
      - 256
      activation: elu
      obs_normalization: true
      distribution_cfg:
        class_name: GaussianDistribution
        init_std: 1.0
        std_type: scalar
    critic:
      class_name: MLPModel
      hidden_dims:
      - 256
      - 256
      activation: elu
      obs_normalization: true
    algorithm:
      class_name: lafite_core.training.ppo:LafitePPO
      num_learning_epochs: 5
      num_mini_batches: 4
      clip_param: 0.2
      gamma: 0.99
      lam: 0.95
      value_loss_coef: 1.0
      entropy_coef: 0.005
      learning_rate: 0.0003
      max_grad_norm: 1.0
      schedule: fixed
      desired_kl: 0.01
    logger: tensorboard
  learner: sac
  options:
    learning_starts: 5000
    batch_size: 128
    train_freq: 1
    gradient_steps: 8
    policy_kwargs:
      net_arch:
      - 256
      - 256
    critic_anchor: true
    log_every: 4096
    checkpoint_every: 20480
eval:
  episodes: 100
  seed: 1000000
  video: false
  video_episodes: 3
  camera: frontview
  video_size: 256
