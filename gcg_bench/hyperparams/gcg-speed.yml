# The baseline of gcg-uncertain: the same ensemble and speed-dependent cost with lambda_STD = 0,
# risk = sigmoid(E[f]) (fixed by the algorithm name).
# Speed-dependent cost: per step task_weight * (v - target)^2 + risk * collision_weight * v^2,
# v [m/s] from the env's speed_range (GCGHallway-v0-speed: 0.5 to 4, GCGForest3D-v0: 0.5 to 3
# m/s), target = the top speed.
# Otherwise gcg.yml's budget-fitting settings (K = 256, 1 gradient step per env step, lr 3e-4).
# rl-baselines3-zoo's format: one section per env id with policy, n_timesteps (the budget in env
# steps) and the constructor arguments. `.defaults` is not an env id: it holds the values each
# section merges (`<<: *defaults`). (The zoo cannot train GCG.)
# Runner keys: policy, n_envs, n_timesteps. Every other key is a GCG constructor argument.
.defaults: &defaults
  policy: CnnPolicy
  n_envs: 1
  num_samples: 256
  learning_rate: 3.0e-4
  batch_size: 32
  gradient_steps: 1
  learning_starts: 1000
  buffer_size: 100000
  ensemble_size: 5
  dropout: 0.1
  mc_samples: 10
  speed_cost:
    task_weight: 1.0
    collision_weight: 10.0
# Both envs at the 50k-step budget, nothing tuned for either (docs/benchmarks.md runs the
# forest's at seeds 10-12).
GCGHallway-v0-speed:
  <<: *defaults
  n_timesteps: 50000
GCGForest3D-v0:
  <<: *defaults
  n_timesteps: 50000
