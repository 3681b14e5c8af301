# GCG, collision preset (Kahn et al. 2018, "our approach"): H = 16 collision probabilities,
# sigmoid cross-entropy, no bootstrap. The paper uses K = 4096 samples, 4 gradient steps per env
# step and lr 1e-4; on a 2-core CPU that costs ~170 ms per env step, so the benchmark uses the
# settings docs/benchmarks.md measured to fit a 50k-step run in about 30 minutes.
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
# Discrete actions explore like dqn.yml at a 50k budget: epsilon 1 -> 0.01 over the first 10k
# steps (GCG's own default is 1 -> 0.1 -> 0.01 at 0, 25k, 50k).
GCGHallwayDiscrete-v0:
  exploration_schedule: [[0, 1.0], [10000, 0.01]]
highway-fast-v0:
  exploration_schedule: [[0, 1.0], [10000, 0.01]]
GCGHallway-v0: {}
