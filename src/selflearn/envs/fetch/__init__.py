"""Object fetching (PGP's robot domains): domains ``fetch-known`` and ``fetch-unknown`` (docs/fetching.md).

A target object stands on a shelf, completely hidden from the camera behind other objects; the robot
must bring it into a goal square in few actions, and pulling the target out rashly knocks an occluder
off the shelf. The modules, bottom up:

    scene         the scene's and the task's numbers, state and action layouts, supports
    geometry      object parts, footprint overlap tests, signed distances to the solids
    transition    the analytic rules of PICK and PLACE, rewards, termination
    camera        the fixed camera and the ray caster (``render``)
    likelihood    the observation layout, object point clouds, Z(o | s')
    start_scenes  the reference's rejection sampler of start states (the prior b0)
    proposal      states that could have produced an image (the filter's deprivation recovery)
    guide         random actions, the rollout policy, ``FetchGuide`` (unguided POMCPOW)
    model         ``FetchModel``: one problem as a POMDP model
    mujoco_world  ``MujocoWorld``: MuJoCo as the executing world and the referee (``check_agreement``)
    draw          pictures of episodes
    domain        ``FetchDomain``, its registration and settings; hands the world factory to the model
    known         domain ``fetch-known``: boxes of known size
    unknown       domain ``fetch-unknown``: boxes, cylinders and L-shapes of unknown size

Importing the package registers both domains (``DOMAINS.discover("selflearn.envs")`` imports it).
"""

from selflearn.envs.fetch import known, unknown  # noqa: F401  (register the domains)
