"""gcg-nav environments: Gymnasium hallways for learning collision-free navigation from images.

Importing this package registers every env id (idempotently)::

    import gymnasium as gym
    import gcg_envs

    env = gym.make("GCGHallway-v0", render_mode="rgb_array")

It imports neither torch nor stable-baselines3, nor pybullet: the 3D envs need the 3d extra,
``pip install "gcg-nav[3d]"``, and ``gym.make`` of one without it raises an ``ImportError`` that
says so.
"""

from __future__ import annotations

import gymnasium as gym

from gcg_envs.config import default_config

__all__ = ["ENV_IDS", "ENV_IDS_3D", "__version__", "default_config", "register_envs"]
__version__ = "0.2.0"

#: The 2D env ids and their entry points (pymunk: always importable).
ENV_IDS: dict[str, str] = {
    "GCGHallway-v0": "gcg_envs.hallway2d:HallwayEnv",
    "GCGHallwayDiscrete-v0": "gcg_envs.hallway2d:HallwayDiscreteEnv",
    "GCGHallwayEmpty-v0": "gcg_envs.hallway2d:HallwayEmptyEnv",
}

#: The 3D env ids (pybullet, the 3d extra); registered like the others, pybullet is imported only
#: by make().
ENV_IDS_3D: dict[str, str] = {
    "GCGHallway3D-v0": "gcg_envs.hallway3d:Hallway3DEnv",
    "GCGForest3D-v0": "gcg_envs.forest3d:Forest3DEnv",
}


def register_envs() -> None:
    """Register every id of :data:`ENV_IDS` and :data:`ENV_IDS_3D` with Gymnasium; a no-op for
    ids already there."""
    for env_id, entry_point in {**ENV_IDS, **ENV_IDS_3D}.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


register_envs()
