"""The five FAILURE tasks as Gymnasium environments (installed as ``fino_sim.envs``).

Registered through the ``gymnasium.envs`` entry-point group with lazy string entry points, so
``gymnasium.make("fino_sim/Pour-v0")`` works after install without importing MuJoCo up front.
"""
from fino_sim.config import TASKS

_ENTRY = {
    "push": "fino_sim.envs.push:PushEnv",
    "place": "fino_sim.envs.place:PickPlaceEnv",
    "pour": "fino_sim.envs.pour:PourEnv",
    "put_in": "fino_sim.envs.put_in:PlaceInEnv",
    "put_on": "fino_sim.envs.put_on:PutOnEnv",
}


def register_envs() -> None:
    """Register every task id (idempotent)."""
    from gymnasium.envs.registration import register, registry

    for task, env_id in TASKS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=_ENTRY[task], kwargs={"task": task}, disable_env_checker=False)
