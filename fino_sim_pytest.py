"""fino-sim's pytest plugin (entry point ``pytest11``: ``fino_sim``): generated episodes as fixtures, ``--fino-cache``.

::

    def test_loud_drops(fino_episodes):
        for obs, truth in fino_episodes(task="place", mode="drop", n=4):
            ...

Fixtures:

* ``fino_episodes(task, mode=None, n=8, **options)``: a factory returning ``[(observation, truth), ...]`` of
  cached generated episodes (:func:`fino_sim.testing.episodes`; options: severity, robot, size, fps, seed,
  twins, workers).
* ``fino_cache``: the cache folder those episodes (and ``fino_sim.testing``'s checks) use.

Option ``--fino-cache DIR`` (or the ini value ``fino_cache``) sets that folder; it is the same as
``FINO_SIM_CACHE=DIR`` for the session (the variable is set while the session runs, so ``assert_detects``
called directly in a test uses it too). Default: :func:`fino_sim.config.cache_root` (``$FINO_SIM_CACHE``, else
``$XDG_CACHE_HOME/fino-sim``, else ``~/.cache/fino-sim``).

The plugin is a top-level module, not part of the ``fino_sim`` package: pytest imports every ``pytest11``
plugin at start-up, and importing ``fino_sim`` selects the headless render backend (``MUJOCO_GL``) and
registers Gymnasium ids. Here ``fino_sim`` is imported only inside the fixtures, so a session that uses none
of them imports neither fino_sim nor MuJoCo.
"""
from __future__ import annotations

import os

import pytest

CACHE_ENV = "FINO_SIM_CACHE"  # the variable fino_sim.config.cache_root reads (not imported: see above)
#: The cache variable's value before the session set it (None: it was unset); absent when --fino-cache is not given.
_SAVED = pytest.StashKey[object]()


def pytest_addoption(parser):
    group = parser.getgroup("fino_sim", "fino-sim generated episodes")
    group.addoption("--fino-cache", action="store", dest="fino_cache", default=None, metavar="DIR",
                    help=f"cache folder of fino-sim's generated episodes (sets ${CACHE_ENV} for the session; "
                         f"default ${CACHE_ENV}, else $XDG_CACHE_HOME/fino-sim, else ~/.cache/fino-sim)")
    parser.addini("fino_cache", "cache folder of fino-sim's generated episodes (like --fino-cache)", default="")


def pytest_configure(config):
    chosen = config.getoption("fino_cache") or config.getini("fino_cache")
    if chosen:
        config.stash[_SAVED] = os.environ.get(CACHE_ENV)
        os.environ[CACHE_ENV] = os.path.abspath(os.path.expanduser(str(chosen)))


def pytest_unconfigure(config):
    if _SAVED in config.stash:
        old = config.stash[_SAVED]
        if old is None:
            os.environ.pop(CACHE_ENV, None)
        else:
            os.environ[CACHE_ENV] = old


@pytest.fixture(scope="session")
def fino_cache():
    """The folder of fino-sim's cache: ``--fino-cache``, else :func:`fino_sim.config.cache_root`."""
    from fino_sim.config import cache_root

    return cache_root()


@pytest.fixture
def fino_episodes(fino_cache):
    """``fino_episodes(task, mode=None, n=8, **options) -> [(observation, truth), ...]`` from the cache.

    Episodes missing from the cache are generated first (headless, in this process by default).
    """
    from fino_sim.testing import episodes

    def make(task, mode=None, n=8, **options):
        return episodes(task, mode, n, cache=fino_cache, **options)

    return make
