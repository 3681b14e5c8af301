# GCG, nstep_double_q preset (the paper's 5-step double Q-learning): N = 5 value outputs, MSE
# to an N-step double-Q target scored by a target network. Same budget-fitting settings as gcg.yml
# (K = 256 samples, 1 gradient step per env step, lr 3e-4) so the presets differ only in the graph.
# `default` applies to every env; an env's section overrides it (rl-baselines3-zoo style).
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
GCGHallwayDiscrete-v0: {}
GCGHallway-v0: {}
highway-fast-v0: {}
