# The baseline of gcg-uncertain: the same ensemble and speed-dependent cost with lambda_STD = 0,
# risk = sigmoid(E[f]) (fixed by the algorithm name).
# Speed-dependent cost: per step task_weight * (v - target)^2 + risk * collision_weight * v^2,
# v [m/s] from the env's speed_range (GCGHallway-v0-speed: 0.5 to 4, GCGForest3D-v0: 0.5 to 3
# m/s), target = the top speed.
# Otherwise gcg.yml's budget-fitting settings (K = 256, 1 gradient step per env step, lr 3e-4).
# Runner keys: policy, n_envs. Every other key is a GCG constructor argument.
default:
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
GCGHallway-v0-speed: {}
