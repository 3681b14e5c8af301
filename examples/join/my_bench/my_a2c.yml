# MyA2C's hyperparameters in rl-baselines3-zoo's format, as gcg-bench's own files: one section per
# env id with policy, n_timesteps (the budget in env steps) and the constructor arguments.
.defaults: &defaults
  policy: CnnPolicy
  n_envs: 1
  n_timesteps: 50000
  n_steps: 16
  learning_rate: 7.0e-4
GCGHallway-v0: *defaults
GCGHallwayDiscrete-v0: *defaults
GCGHallway3D-v0: *defaults
