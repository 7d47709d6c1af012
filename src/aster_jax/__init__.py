"""aster-jax: JAX end-to-end training of attitude-aware flight for a quadrotor with a
cable-suspended payload (a reproduction of the ASTER paper).

Modules: ``dynamics`` (hybrid taut/slack physics), ``so3`` (rotations), ``hdss`` (state
seeding), ``sampler`` (random waypoints), ``observation`` (the policy's inputs), ``config``
(the configuration tree), ``env`` (brax environment), ``tracks`` (waypoint tracks), ``ppo``
(trainer), ``train`` (the host loop), ``rundir`` (run directories), ``recipe`` (training
lineages as data), ``evaluate``, ``export``, ``expert``, ``cli`` (the ``aster-jax`` command).
"""

__version__ = "0.1.0"
