"""Import direction: a module imports only from its own layer or the layers below it.

The layers, lowest first (a module belongs to the first entry whose name is the module or a
package above it):

0. ``base``: ``fino_sim.tasks`` (the task registry), ``fino_sim.config``, ``fino_sim._logging``,
   ``fino_sim.metrics`` (pure scoring functions), ``fino_sim.assets`` (data files).
1. ``sensors``: ``fino_sim.sensors`` (camera, contacts, audio materials, synthesis, streaming).
2. ``experts``: ``fino_sim.failures`` (what to inject), ``fino_sim.policies`` (the scripted experts).
3. ``envs``: ``fino_sim.envs`` (scene, physics checks, recorder, the task envs; they run the experts).
4. ``episodes``: ``fino_sim.episode``, ``fino_sim.rollout`` (an env run into an Episode).
5. ``data``: ``fino_sim.data`` (layout, writer, reader, preprocessing, stats, pictures).
6. ``runs``: ``fino_sim.jobs`` (and its Ray backend ``fino_sim.jobs_ray``), ``fino_sim.validate``,
   ``fino_sim.data.generate`` (many episodes).
7. ``detection``: ``fino_sim.detector``, ``fino_sim.eval``, ``fino_sim.testing`` (models, their evaluation and
   the detection checks for users' test suites).
8. ``cli``: ``fino_sim.cli``.

The package itself (``fino_sim/__init__.py``) is outside the layers: it only selects the headless
render backend, registers the Gymnasium ids and imports its public names lazily, and every module
may ``import fino_sim`` (for the render backend). Imports are read from the source with ``ast``
(function-level and ``TYPE_CHECKING`` imports included), nothing is imported. A module in no
layer fails the test: a new module is placed here when it is added.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "fino_sim"


def package_dirs() -> dict[str, str]:
    """Installed package -> source folder: the ``PACKAGE_DIR`` literal of setup.py (read, not run)."""
    for node in ast.parse((ROOT / "setup.py").read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "PACKAGE_DIR" for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py has no PACKAGE_DIR = {...}")

LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("base", ("fino_sim.tasks", "fino_sim.config", "fino_sim._logging", "fino_sim.metrics", "fino_sim.seeds",
              "fino_sim.assets", "fino_sim.domains")),
    ("sensors", ("fino_sim.sensors",)),
    ("experts", ("fino_sim.failures", "fino_sim.policies")),
    ("envs", ("fino_sim.envs",)),
    ("episodes", ("fino_sim.episode", "fino_sim.rollout")),
    ("data", ("fino_sim.data",)),
    ("runs", ("fino_sim.jobs", "fino_sim.jobs_ray", "fino_sim.validate", "fino_sim.data.generate")),
    ("detection", ("fino_sim.detector", "fino_sim.eval", "fino_sim.testing")),
    ("cli", ("fino_sim.cli",)),
]


def layer_of(module: str) -> int | None:
    """Index of the module's layer; the most specific entry wins (``fino_sim.data.generate`` is a run)."""
    best = None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if module == p or module.startswith(p + "."):
                if best is None or len(p) > best[1]:
                    best = (i, len(p))
    return None if best is None else best[0]


def source_modules() -> dict[str, tuple[Path, bool]]:
    """Module name -> (file, is a package) for every .py file of the installed package."""
    out = {}
    for package, folder in package_dirs().items():
        for f in sorted((ROOT / folder).rglob("*.py")):
            parts = [p for p in f.relative_to(ROOT / folder).with_suffix("").parts if p != "__init__"]
            out[".".join([package, *parts])] = (f, f.name == "__init__.py")
    return out


def imported_modules(module: str, source: str, is_package: bool, known: set[str]) -> set[str]:
    """The fino_sim modules ``source`` imports (``from pkg import sub`` counts as ``pkg.sub``)."""
    deps = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            deps.update(a.name for a in node.names if a.name.split(".")[0] == PACKAGE)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != PACKAGE:
                continue
            subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in known]
            deps.update(subs or [target])
    return deps


def violations(sources: dict[str, tuple[str, bool]]) -> list[str]:
    """Every upward import (and every module in no layer) among ``sources``: name -> (source, is package)."""
    known = set(sources)
    out = []
    for module, (source, is_package) in sorted(sources.items()):
        if module == PACKAGE:
            continue
        own = layer_of(module)
        if own is None:
            out.append(f"{module} is in no layer: add it to LAYERS in tests/test_layers.py")
            continue
        for dep in sorted(imported_modules(module, source, is_package, known)):
            if dep == PACKAGE or dep == module:
                continue
            theirs = layer_of(dep)
            if theirs is None:
                out.append(f"{module} imports {dep}, which is in no layer")
            elif theirs > own:
                out.append(f"{module} ({LAYERS[own][0]}) imports {dep} ({LAYERS[theirs][0]}), a layer above it")
    return out


def test_no_module_imports_a_layer_above_it():
    sources = {m: (f.read_text(), pkg) for m, (f, pkg) in source_modules().items()}
    assert len(sources) > 30, sorted(sources)   # the walk found the package
    bad = violations(sources)
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module, source, expected", [
    ("fino_sim.envs.scene", "from fino_sim.validate import quiet_robosuite_logs",
     "fino_sim.envs.scene (envs) imports fino_sim.validate (runs), a layer above it"),
    ("fino_sim.sensors.contacts", "def f():\n    from ..rollout import run_episode\n",
     "fino_sim.sensors.contacts (sensors) imports fino_sim.rollout (episodes), a layer above it"),
    ("fino_sim.data.writer", "from fino_sim import cli",
     "fino_sim.data.writer (data) imports fino_sim.cli (cli), a layer above it"),
    ("fino_sim.newthing", "import numpy", "fino_sim.newthing is in no layer: add it to LAYERS in tests/test_layers.py"),
])
def test_checker_reports_upward_imports(module, source, expected):
    sources = {module: (source, False), "fino_sim.validate": ("", False), "fino_sim.rollout": ("", False),
               "fino_sim.cli": ("", False)}
    assert expected in violations(sources)


def test_checker_allows_downward_and_same_layer_imports():
    sources = {
        "fino_sim.envs.base": ("from fino_sim.config import ROBOTS\nfrom .physics import runaway\nimport fino_sim\n",
                               False),
        "fino_sim.envs.physics": ("import numpy as np\n", False),
        "fino_sim.config": ("from .tasks import REGISTRY\n", False),
        "fino_sim.tasks": ("", False),
        "fino_sim.data.generate": ("from ..jobs import run_jobs\nfrom .writer import write_episode\n", False),
        "fino_sim.jobs": ("", False),
        "fino_sim.data.writer": ("", False),
    }
    assert violations(sources) == []
