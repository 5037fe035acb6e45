"""The package list, found rather than written out (all other packaging settings are in pyproject.toml).

The installed package ``fino_sim`` is built from four source folders: ``fino_sim/`` itself and the
top-level ``envs/``, ``detector/`` and ``assets/`` (the project's layout), installed as
``fino_sim.envs``, ``fino_sim.detector`` and ``fino_sim.assets``. Every package below them (a folder
with an ``__init__.py``) is found here, so a new subpackage is part of a ``pip install .`` without
editing a list. ``.ci/run`` imports every module from such an install.
"""
from setuptools import find_packages, setup

#: Installed package -> source folder.
PACKAGE_DIR = {
    "fino_sim": "fino_sim",
    "fino_sim.envs": "envs",
    "fino_sim.detector": "detector",
    "fino_sim.assets": "assets",
}

setup(
    package_dir=PACKAGE_DIR,
    packages=[name for package, folder in PACKAGE_DIR.items()
              for name in [package, *(f"{package}.{sub}" for sub in find_packages(folder))]],
    # The pytest plugin (entry point pytest11) is a top-level module so that pytest can load it without
    # importing fino_sim, whose import sets MUJOCO_GL.
    py_modules=["fino_sim_pytest"],
)
