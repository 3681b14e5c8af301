# SB3 DQN on images, after rl-baselines3-zoo's Atari settings (lr 1e-4, batch 32, train every
# 4 steps, target update 1000, final epsilon 0.01) scaled to a 50k-step budget: learning starts
# after 1000 steps (zoo: 100k) and epsilon decays over the first 20% (10k steps; zoo: 10% of 10M).
# rl-baselines3-zoo's format: one section per env id with policy, n_timesteps (the budget in env
# steps) and the constructor arguments, so `python -m rl_zoo3.train --algo dqn --env <id>
# --gym-packages gcg_envs --conf-file gcg_bench/hyperparams/dqn.yml` trains with them.
# `.defaults` is not an env id: it only holds the shared values that each section merges
# (`<<: *defaults`) and overrides.
# Runner keys: policy, n_envs, n_timesteps. Every other key is a DQN constructor argument.
.defaults: &defaults
  policy: CnnPolicy
  n_envs: 1
  learning_rate: 1.0e-4
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 32
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 1000
  exploration_fraction: 0.2
  exploration_final_eps: 0.01
  optimize_memory_usage: false
# GCGHallwayDiscrete-v0: one gradient step per env step (as GCG takes), chosen over `.defaults`,
# lr 5e-4 and target update 250 with exploration 0.1 on seeds 1000-1001 (docs/benchmarks.md,
# "Hyperparameters of the comparison").
GCGHallwayDiscrete-v0:
  <<: *defaults
  n_timesteps: 50000
  train_freq: 1
# highway-fast-v0 (not tuned here, the rule fixed before any run): highway-env's own SB3 DQN
# settings for its grayscale images (its scripts/sb3_highway_dqn_cnn.py), which explore over
# the first 70% of the budget; GCG and PPO follow the same rule (docs/benchmarks.md,
# "Hyperparameters of the comparison"). The comparison there ran 15k env steps.
highway-fast-v0:
  <<: *defaults
  n_timesteps: 15000
  learning_rate: 5.0e-4
  buffer_size: 15000
  learning_starts: 200
  batch_size: 32
  gamma: 0.8
  train_freq: 1
  gradient_steps: 1
  target_update_interval: 50
  exploration_fraction: 0.7
  exploration_final_eps: 0.05
