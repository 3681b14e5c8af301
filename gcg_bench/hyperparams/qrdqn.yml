# sb3-contrib QR-DQN on images, after rl-baselines3-zoo's Atari settings (QR-DQN's own: lr 5e-5,
# batch 32, 200 quantiles, train every 4 steps, final epsilon 0.01) scaled to a 50k-step budget
# as dqn.yml's are: learning starts after 1000 steps (zoo: 50k of 10M), epsilon decays over the
# first 20% (10k steps), the target net is updated every 1000 steps (QR-DQN's default 10k of 10M
# would not update it in a 50k run) and the buffer holds the whole run.
# rl-baselines3-zoo's format: one section per env id with policy, n_timesteps (the budget in env
# steps) and the constructor arguments, so `python -m rl_zoo3.train --algo qrdqn --env <id>
# --gym-packages gcg_envs --conf-file gcg_bench/hyperparams/qrdqn.yml` trains with them.
# `.defaults` is not an env id: it holds the values each section merges (`<<: *defaults`).
# Runner keys: policy, n_envs, n_timesteps. Every other key is a QR-DQN constructor argument.
.defaults: &defaults
  policy: CnnPolicy
  n_envs: 1
  learning_rate: 5.0e-5
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 32
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 1000
  exploration_fraction: 0.2
  exploration_final_eps: 0.01
  optimize_memory_usage: false
# GCGHallwayDiscrete-v0: a gradient step per env step at lr 1e-4 (Q2), chosen on seeds 1000-1001
# over `.defaults` (Q0) and a gradient step per env step at lr 5e-5 (Q1) (docs/benchmarks.md,
# "Hyperparameters of the comparison").
GCGHallwayDiscrete-v0:
  <<: *defaults
  n_timesteps: 50000
  learning_rate: 1.0e-4
  train_freq: 1
# highway-fast-v0 (not tuned here): dqn.yml's rule, highway-env's own SB3 DQN settings at the
# comparison's 15k steps.
highway-fast-v0:
  <<: *defaults
  n_timesteps: 15000
  learning_rate: 5.0e-4
  buffer_size: 15000
  learning_starts: 200
  gamma: 0.8
  train_freq: 1
  target_update_interval: 50
  exploration_fraction: 0.7
  exploration_final_eps: 0.05
