"""Training: Lafite's rsl-rl runner and PPO subclass, the env adapter, resume, evaluation, saved runs, plots."""
