"""The FAILURE tasks as Gymnasium environments (installed as ``fino_sim.envs``).

The ids and entry points come from the task registry (:mod:`fino_sim.tasks`). Registered with lazy
string entry points (also through the ``gymnasium.envs`` entry-point group), so that
``gymnasium.make("fino_sim/Pour-v0")`` works after install without importing MuJoCo up front.
"""
from fino_sim.tasks import REGISTRY


def register_envs() -> None:
    """Register every task id (idempotent)."""
    from gymnasium.envs.registration import register, registry

    for name, task in REGISTRY.items():
        if task.env_id not in registry:
            register(id=task.env_id, entry_point=task.env, kwargs={"task": name}, disable_env_checker=False)
