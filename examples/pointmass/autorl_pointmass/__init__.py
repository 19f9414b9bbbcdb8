"""A user's own gymnasium env, for autorl's worked example (examples/README section in the
project's README): importing this package registers `PointMassReach-v0`.

autorl's worker imports the packages a study declares (`[env] packages`) before
`gymnasium.make`, which is all a package like this needs to do.
"""

from gymnasium.envs.registration import register

from .env import PointMassReach

__all__ = ["PointMassReach"]

register(
    id="PointMassReach-v0",
    entry_point="autorl_pointmass.env:PointMassReach",
    max_episode_steps=100,
)
