"""Stable-Baselines3's ``BitFlippingEnv`` registered as a Gymnasium id, so selflearn can train on it.

``selflearn train --env peers.sb3_bitflip:SB3BitFlip15-v0 ...`` (with ``benchmarks`` on ``PYTHONPATH``)
or ``RunConfig(env="peers.sb3_bitflip:SB3BitFlip15-v0")``: Gymnasium imports this module, which registers
the id. The env is SB3's own class, unchanged: n = 15 bits, discrete actions, a random start state, the
fixed goal of all ones, reward 0 on reaching it (the episode then ends) and -1 otherwise, at most 15 flips.
"""

from gymnasium.envs.registration import register, registry

SB3_BITFLIP_ID = "SB3BitFlip15-v0"

if SB3_BITFLIP_ID not in registry:
    register(id=SB3_BITFLIP_ID, entry_point="stable_baselines3.common.envs:BitFlippingEnv",
             kwargs=dict(n_bits=15, continuous=False, max_steps=15))
