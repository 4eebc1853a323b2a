"""The paper's 2D biped (its servo-hip robot, or the hip spring of its
equations) as Gymnasium environments, on the same Rust simulator, the same
observation and the same action map as biped-a3c's A3C.

Importing the package registers ``BipedServo-v0`` (the default robot) and
``BipedSpring-v0``::

    import gymnasium as gym
    import biped_a3c  # noqa: F401  (registers the environments)

    env = gym.make("BipedServo-v0", variant="s4")
"""

from gymnasium.envs.registration import register, registry

from biped_a3c.envs import BipedEnv
from biped_a3c.vector import BipedVectorEnv

__all__ = ["BipedEnv", "BipedVectorEnv", "ENV_IDS", "register_envs"]

#: The registered environment ids and their hip models.
ENV_IDS = {"BipedServo-v0": "servo", "BipedSpring-v0": "spring"}


def register_envs() -> None:
    """Registers the environments (done on import; idempotent)."""
    for env_id, hip in ENV_IDS.items():
        if env_id not in registry:
            register(
                id=env_id,
                entry_point="biped_a3c.envs:BipedEnv",
                vector_entry_point="biped_a3c.vector:BipedVectorEnv",
                kwargs={"hip": hip},
            )


register_envs()
