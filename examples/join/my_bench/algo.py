"""Your algorithm: any SB3-style class that gcg-bench can build as ``cls(policy=..., env=...,
seed=..., device=..., verbose=..., **hyperparameters)`` and then ``learn(total_timesteps,
callback=...)``, ``predict(obs, deterministic=True)``, ``save(path)`` and ``cls.load(path)``, as
every SB3 algorithm does."""

from __future__ import annotations

from stable_baselines3 import A2C


class MyA2C(A2C):
    """SB3's A2C, unchanged: put your own algorithm in its place."""
