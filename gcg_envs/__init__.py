"""gcg-nav environments: Gymnasium hallways for learning collision-free navigation from images.

Importing this package registers every env id (idempotently)::

    import gymnasium as gym
    import gcg_envs

    env = gym.make("GCGHallway-v0", render_mode="rgb_array")

It imports neither torch nor stable-baselines3.
"""

from __future__ import annotations

import gymnasium as gym

from gcg_envs.config import default_config

__all__ = ["ENV_IDS", "__version__", "default_config", "register_envs"]
__version__ = "0.1.0"

#: Every registered env id and its entry point.
ENV_IDS: dict[str, str] = {
    "GCGHallway-v0": "gcg_envs.hallway2d:HallwayEnv",
    "GCGHallwayDiscrete-v0": "gcg_envs.hallway2d:HallwayDiscreteEnv",
    "GCGHallwayEmpty-v0": "gcg_envs.hallway2d:HallwayEmptyEnv",
}


def register_envs() -> None:
    """Register every id of :data:`ENV_IDS` with Gymnasium; a no-op for ids already there."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


register_envs()
