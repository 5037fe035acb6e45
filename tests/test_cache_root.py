"""One cache folder for every on-disk cache: fino_sim.config.cache_root and the caches that use it."""
from __future__ import annotations

from pathlib import Path

import pytest

from fino_sim.config import CACHE_ENV, cache_root


@pytest.fixture
def env(monkeypatch, tmp_path):
    """No cache variables set and a fake home folder; returns a setter for the variables."""
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))

    def set_(name, value):
        monkeypatch.setenv(name, value)
    return set_


def test_default_is_fino_sim_under_the_home_cache(env, tmp_path):
    assert cache_root() == tmp_path / "home" / ".cache" / "fino-sim"


def test_xdg_cache_home_moves_it(env, tmp_path):
    env("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "xdg" / "fino-sim"


def test_fino_sim_cache_wins_and_expands_the_home_folder(env, tmp_path):
    env("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    env(CACHE_ENV, "~/mine")
    assert cache_root() == tmp_path / "home" / "mine"


def test_an_empty_variable_counts_as_unset(env, tmp_path):
    env(CACHE_ENV, "")
    env("XDG_CACHE_HOME", "")
    assert cache_root() == tmp_path / "home" / ".cache" / "fino-sim"


def test_every_cache_is_a_subfolder_of_the_one_root(env, tmp_path):
    import fino_sim.envs.posture as posture
    from fino_sim.eval import cache as eval_cache
    from fino_sim.testing import checks

    env(CACHE_ENV, str(tmp_path / "c"))
    assert posture.cache_dir() == tmp_path / "c" / "posture"
    assert eval_cache.cache_root() == tmp_path / "c"
    assert checks._root(None) == tmp_path / "c"
    assert checks._root(tmp_path / "given") == tmp_path / "given"   # an explicit folder still wins


@pytest.mark.sim
def test_decimated_meshes_go_to_the_root_s_meshes_folder(env, tmp_path):
    from test_camera import _soup_sphere_obj

    from fino_sim.envs.meshes import decimate_visual_meshes

    obj = tmp_path / "ball.obj"
    _soup_sphere_obj(obj)
    xml = f"""<mujoco><asset><mesh name="ball_vis" file="{obj}"/></asset><worldbody>
      <geom type="mesh" mesh="ball_vis" contype="0" conaffinity="0" group="1"/></worldbody></mujoco>"""
    env(CACHE_ENV, str(tmp_path / "c"))
    out = decimate_visual_meshes(xml, 0.1, min_faces=1000, method="cluster")
    written = sorted((tmp_path / "c" / "meshes").glob("ball_vis_*.obj"))
    assert len(written) == 1 and str(written[0]) in out
    assert Path(written[0]).stat().st_size > 0
