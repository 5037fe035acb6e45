"""Import every module of an installed (not editable) fino_sim; run by ``.ci/run`` in a scratch venv.

Usage: ``python import_all.py SOURCE_ROOT``, from outside the source tree. Every module of the source
folders (``PACKAGE_DIR`` in SOURCE_ROOT/setup.py) must be in the install, import, and come from the
install itself (not from the source tree or an editable install). Exits 1 naming each one that does not.
"""
from __future__ import annotations

import ast
import importlib
import pkgutil
import sys
import sysconfig
from pathlib import Path


def package_dir(setup_py: Path) -> dict[str, str]:
    """The ``PACKAGE_DIR = {...}`` literal of setup.py (read, not run)."""
    for node in ast.parse(setup_py.read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "PACKAGE_DIR" for t in node.targets):
            return ast.literal_eval(node.value)
    raise SystemExit(f"{setup_py}: no PACKAGE_DIR = {{...}} assignment")


def source_modules(root: Path) -> set[str]:
    names = set()
    for package, folder in package_dir(root / "setup.py").items():
        for f in (root / folder).rglob("*.py"):
            parts = [p for p in f.relative_to(root / folder).with_suffix("").parts if p != "__init__"]
            names.add(".".join([package, *parts]))
    return names


def main(root: str) -> int:
    root_path = Path(root).resolve()
    site = Path(sysconfig.get_paths()["purelib"]).resolve()
    problems = []
    import fino_sim

    top = Path(fino_sim.__file__).resolve()
    if not top.is_relative_to(site):
        print(f"fino_sim imports from {top}, not from the install under {site}", file=sys.stderr)
        return 1
    installed = {"fino_sim"}
    for info in pkgutil.walk_packages(fino_sim.__path__, "fino_sim.",
                                      onerror=lambda name: problems.append(f"{name}: cannot be imported")):
        installed.add(info.name)
    for name in sorted(source_modules(root_path) - installed):
        problems.append(f"{name}: in the source tree but not in the install")
    for name in sorted(installed):
        try:
            module = importlib.import_module(name)
        except Exception as e:  # every failure is reported, not just the first
            problems.append(f"{name}: import failed: {type(e).__name__}: {e}")
            continue
        where = Path(module.__file__).resolve()
        if not where.is_relative_to(site):
            problems.append(f"{name}: imported from {where}, outside the install")
    for p in problems:
        print(p, file=sys.stderr)
    print(f"{len(installed)} modules installed under {site}; {len(problems)} problem(s)")
    return 1 if problems else 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python import_all.py SOURCE_ROOT")
    sys.exit(main(sys.argv[1]))
