"""The conftest hook: a test that compiles a MuJoCo model without ``@pytest.mark.sim`` fails, in its own
code or in a fixture set up for it; a marked one runs. The inner tests run in a child pytest with this
conftest and compile a one-geom model (milliseconds), so this check stays in the fast suite."""
from __future__ import annotations

import shutil
from pathlib import Path

pytest_plugins = ["pytester"]

INNER = '''
import mujoco
import pytest

XML = "<mujoco><worldbody><geom type='sphere' size='.1'/></worldbody></mujoco>"


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(XML)


def test_unmarked_compiles():
    mujoco.MjModel.from_xml_string(XML)


def test_unmarked_fixture_compiles(model):
    pass


@pytest.mark.sim
def test_marked_compiles():
    assert mujoco.MjModel.from_xml_string(XML).ngeom == 1


def test_unmarked_without_mujoco():
    assert True
'''


def test_unmarked_test_that_compiles_a_model_fails(pytester):
    shutil.copy(Path(__file__).with_name("conftest.py"), pytester.path / "conftest.py")
    pytester.makeini("[pytest]\nmarkers =\n    sim: runs MuJoCo\n")
    pytester.makepyfile(test_inner=INNER)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2, failed=1, errors=1)
    out = result.stdout.str()
    for name in ("test_unmarked_compiles", "test_unmarked_fixture_compiles"):
        assert f"test_inner.py::{name} compiles a MuJoCo model" in out, out
    assert "not marked @pytest.mark.sim" in out
