"""Detection tests for a user's CI: ``assert_detects`` and ``assert_no_false_alarms`` on generated episodes.

::

    from fino_sim.testing import assert_detects

    def test_my_detector_sees_drops(my_detector):
        assert_detects(my_detector, task="place", mode="drop", n=8, min_recall=0.8, size=64)

The episodes are generated headless at low resolution by :func:`fino_sim.data.generate.generate` and cached on
disk by :func:`fino_sim.eval.cache.dataset_for` (in :func:`fino_sim.config.cache_root`: ``$FINO_SIM_CACHE``,
else ``$XDG_CACHE_HOME/fino-sim``, else ``~/.cache/fino-sim``), in a folder keyed by the generation options
and the fino-sim version, so a repeated run generates nothing. The detector is anything
:func:`fino_sim.eval.load_detector` takes (an object with ``predict(obs)``, a FINO-Net checkpoint path,
``module:attr`` or a reference detector's name) and is scored by the bench's
:func:`fino_sim.eval.score_episode`. The pytest plugin (module ``fino_sim_pytest``) hands the same episodes to
tests through the ``fino_episodes`` fixture.
"""

_NAMES = {
    "assert_detects": "checks",
    "assert_no_false_alarms": "checks",
    "episodes": "checks",
    "cached_dataset": "checks",
    "EpisodeSet": "checks",
    "EpisodeScore": "checks",
    "DetectionResult": "checks",
    "DetectionAssertionError": "checks",
}

__all__ = sorted(_NAMES)


def __getattr__(name):
    module = _NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'fino_sim.testing' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"fino_sim.testing.{module}"), name)
