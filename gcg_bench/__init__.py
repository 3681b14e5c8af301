"""gcg-bench: train GCG, SB3 DQN and PPO on the same envs, evaluate them alike, and compare.

``gcg-bench run`` (or ``python -m gcg_bench run``) trains every (algorithm, env, seed) with the
hyperparameters of ``gcg_bench/hyperparams/<algo>.yml``; ``gcg-bench report`` writes IQM learning
curves with bootstrap confidence intervals. :func:`gcg_bench.hyperparams.algo_kwargs` gives an
algorithm's constructor arguments on an env, so a script trains with the same settings.
"""
