# SB3 DQN with 5-step returns (n_steps = 5: the algorithm's name fixes it; it is written here so
# that the zoo, which only knows `dqn`, trains the same algorithm), otherwise the same image
# settings as dqn.yml: rl-baselines3-zoo's Atari settings (lr 1e-4, batch 32, train every
# 4 steps, target update 1000, final epsilon 0.01) scaled to a 50k-step budget: learning starts
# after 1000 steps (zoo: 100k) and epsilon decays over the first 20% (10k steps).
# rl-baselines3-zoo's format (`--algo dqn --conf-file gcg_bench/hyperparams/dqn-nstep.yml`): one
# section per env id with policy, n_timesteps (the budget in env steps) and the constructor
# arguments. `.defaults` is not an env id: it holds the values each section merges
# (`<<: *defaults`) and overrides.
# Runner keys: policy, n_envs, n_timesteps. Every other key is a DQN constructor argument.
.defaults: &defaults
  policy: CnnPolicy
  n_envs: 1
  n_steps: 5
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
# GCGHallwayDiscrete-v0: lr 5e-4, chosen over `.defaults`, train_freq 1 and target update 250
# with exploration 0.1 on seeds 1000-1001 (docs/benchmarks.md, "Hyperparameters of the comparison").
GCGHallwayDiscrete-v0:
  <<: *defaults
  n_timesteps: 50000
  learning_rate: 5.0e-4
# highway-fast-v0 (not tuned here): `.defaults` at the comparison's 15k env steps.
highway-fast-v0:
  <<: *defaults
  n_timesteps: 15000
