# SB3 PPO on images, rl-baselines3-zoo's Atari settings: 8 envs x 128 steps per update,
# 4 epochs of batch 256, lr 2.5e-4, clip 0.1, entropy 0.01, value coefficient 0.5.
# rl-baselines3-zoo's format: one section per env id with policy, n_timesteps (the budget in env
# steps, over all n_envs) and the constructor arguments, so `python -m rl_zoo3.train --algo ppo
# --env <id> --gym-packages gcg_envs --conf-file gcg_bench/hyperparams/ppo.yml` trains with them.
# `.defaults` is not an env id: it holds the values each section merges (`<<: *defaults`).
# Runner keys: policy, n_envs, n_timesteps. Every other key is a PPO constructor argument.
.defaults: &defaults
  policy: CnnPolicy
  n_envs: 8
  n_steps: 128
  n_epochs: 4
  batch_size: 256
  learning_rate: 2.5e-4
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
# GCGHallwayDiscrete-v0 and GCGHallway-v0: one env with 512-step rollouts (about 98 updates in
# 50k steps, against 49 for 8 x 128), chosen on each env over `.defaults` and two 4-env settings
# on seeds 1000-1001 (docs/benchmarks.md, "Hyperparameters of the comparison").
GCGHallwayDiscrete-v0: &one_env
  <<: *defaults
  n_timesteps: 50000
  n_envs: 1
  n_steps: 512
  batch_size: 64
  n_epochs: 10
  learning_rate: 3.0e-4
GCGHallway-v0: *one_env
# highway-fast-v0 (not tuned here): highway-env's own SB3 PPO settings (its
# scripts/sb3_highway_ppo.py: 6 envs x 128 steps, batch 64, 10 epochs, lr 5e-4, gamma 0.8, and
# SB3's clip range 0.2 and no entropy bonus), at the comparison's 15k env steps.
highway-fast-v0:
  <<: *defaults
  n_timesteps: 15000
  n_envs: 6
  n_steps: 128
  batch_size: 64
  n_epochs: 10
  learning_rate: 5.0e-4
  gamma: 0.8
  clip_range: 0.2
  ent_coef: 0.0
# The other hallways and the forest (not tuned here): GCGHallway-v0's choice, unchanged.
GCGHallwayEmpty-v0: *one_env
GCGHallway3D-v0: *one_env
GCGForest3D-v0: *one_env
# GCGHallway-v0 with continuous speed (gcg-bench's name; not tuned): `.defaults` at 50k steps.
GCGHallway-v0-speed:
  <<: *defaults
  n_timesteps: 50000
