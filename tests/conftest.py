"""Shared test set-up: the ``sim`` marker is enforced.

A test that compiles a MuJoCo model (building a task env does, and so does a raw MuJoCo scene)
must carry ``@pytest.mark.sim`` (or a module ``pytestmark``), so that ``pytest -m "not sim"``,
the contributor's fast suite, never simulates. The check covers the test's own code and the
fixtures set up for it, in this process; models compiled in child processes are not seen, and a
module fixture already built for a marked test is not built again, so an unmarked test sharing it is
caught when ``-m "not sim"`` runs it without the marked one.

Built envs are shared by the whole session through ``fino_sim.rollout.make_env``'s process cache
(``run_episode`` uses it too): a test that needs an env gets it from ``make_env`` rather than
``gym.make``, which builds a new one.
"""
from __future__ import annotations

import pytest

import fino_sim  # noqa: F401  (sets MUJOCO_GL before mujoco loads: MuJoCo picks its GL backend on import)

#: Node id of the running test (setup and call phases) when it is not marked ``sim``, else None.
_UNMARKED: list[str | None] = [None]
#: MjModel constructors guarded by :func:`_guard` (robosuite compiles its scenes through ``from_xml_string``).
_CONSTRUCTORS = ("from_xml_string", "from_xml_path", "from_binary_path")


def _guard(name: str, original):
    def compile_model(*args, **kwargs):
        if _UNMARKED[0] is not None:
            pytest.fail(f"{_UNMARKED[0]} compiles a MuJoCo model (mujoco.MjModel.{name}: it builds an env or a "
                        "MuJoCo scene) but is not marked @pytest.mark.sim; mark it so that "
                        "'pytest -m \"not sim\"' stays fast", pytrace=True)
        return original(*args, **kwargs)

    return staticmethod(compile_model)


def pytest_configure(config):
    import mujoco

    for name in _CONSTRUCTORS:
        setattr(mujoco.MjModel, name, _guard(name, getattr(mujoco.MjModel, name)))
    if hasattr(mujoco, "MjSpec"):
        original = mujoco.MjSpec.compile

        def compile_spec(self, *args, **kwargs):
            if _UNMARKED[0] is not None:
                pytest.fail(f"{_UNMARKED[0]} compiles a MuJoCo model (mujoco.MjSpec.compile) but is not marked "
                            "@pytest.mark.sim")
            return original(self, *args, **kwargs)

        mujoco.MjSpec.compile = compile_spec


def _watch(item):
    _UNMARKED[0] = None if item.get_closest_marker("sim") else item.nodeid


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    _watch(item)
    try:
        return (yield)
    finally:
        _UNMARKED[0] = None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    _watch(item)
    try:
        return (yield)
    finally:
        _UNMARKED[0] = None

