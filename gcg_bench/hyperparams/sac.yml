# SB3 SAC on images. rl-baselines3-zoo has no image setting for SAC; its nearest, CarRacing-v3
# (an autoencoder's features, 1M steps), scaled to a 50k-step budget: lr 7.3e-4, tau 0.02, gSDE
# (also while warming up), entropy 'auto', learning from step 1000, a buffer of the whole run
# (zoo: 300k of 1M), one env. The zoo's batch 256 with 10 gradient steps every 8 env steps costs
# about 190 ms per gradient step here (one thread, AMD EPYC Zen 5), over 3 hours a run, so the
# budget takes batch 64 and one gradient step per env step (as gcg.yml and dqn.yml do). Actor and
# critic each have their own CNN (SB3's default): chosen on seeds 1000-1001 over one shared CNN
# (which drove 3 m on both seeds), with or without SB3's lr, tau and no gSDE (docs/benchmarks.md,
# "Hyperparameters of the comparison").
# rl-baselines3-zoo's format: one section per env id with policy, n_timesteps (the budget in env
# steps) and the constructor arguments, so `python -m rl_zoo3.train --algo sac --env <id>
# --gym-packages gcg_envs --conf-file gcg_bench/hyperparams/sac.yml` trains with them.
# `.defaults` is not an env id: it holds the values each section merges (`<<: *defaults`).
# Runner keys: policy, n_envs, n_timesteps. Every other key is a SAC constructor argument.
.defaults: &defaults
  policy: CnnPolicy
  n_envs: 1
  learning_rate: 7.3e-4
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 64
  tau: 0.02
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  use_sde: true
  use_sde_at_warmup: true
  optimize_memory_usage: false
# Every env with continuous steering (GCGHallway-v0's choice is taken unchanged by the others).
GCGHallway-v0: &hallway
  <<: *defaults
  n_timesteps: 50000
GCGHallwayEmpty-v0: *hallway
GCGHallway-v0-speed: *hallway
GCGHallway3D-v0: *hallway
GCGForest3D-v0: *hallway
