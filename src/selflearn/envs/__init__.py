"""Environments: Gymnasium envs (registered under ``selflearn/``) and POMDP models.

Ids: ``selflearn/BitFlip-v0`` and ``selflearn/Pendulum-v0`` (the paper's pendulum, 300 steps).
"""

from gymnasium.envs.registration import register, registry as gym_registry

from selflearn.envs.registry import ENVS

_IDS = {
    "selflearn/BitFlip-v0": dict(entry_point="selflearn.envs.bitflip:BitFlipEnv"),
    "selflearn/Pendulum-v0": dict(entry_point="selflearn.envs.pendulum:PaperPendulumEnv", max_episode_steps=300),
    "selflearn/LightDark-v0": dict(entry_point="selflearn.envs.lightdark:LightDarkEnv"),  # PGP's light-dark room, 30 steps
}

for _id, _kwargs in _IDS.items():
    if _id not in gym_registry:
        register(id=_id, **_kwargs)

ENVS.discover("selflearn.envs")  # the env aliases (bitflip, pendulum) register from their own modules
