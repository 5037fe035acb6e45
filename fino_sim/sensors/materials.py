"""The material table (``assets/materials.json``): what each body sounds like and how it touches.

Read by the contact logger (which bodies have a material, their restitution) and by the audio
synthesizer (modes, loudness, roughness, Hertz compliance). Every field is validated on load and a
bad entry names the file, the material and the field.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Optional

from fino_sim.assets import ASSETS_DIR

MATERIALS_FILE = ASSETS_DIR / "materials.json"


@dataclass(frozen=True)
class Material:
    """One entry of the table; units are in the field names, ``modes`` are given at ``ref_size_m``."""

    name: str
    density_kg_m3: float
    youngs_pa: float
    poisson: float
    restitution: float
    loudness_db: float
    ref_size_m: float
    size_exponent: float
    modes: tuple                  # ((freq_hz, gain_db, rt60_s), ...) at ref_size_m
    roughness_db: float
    roughness_beta: float
    click_db: float
    voices: int
    static_modal_mass_kg: float
    source: tuple = ()
    notes: str = ""

    @property
    def hertz_compliance(self) -> float:
        """(1 - nu^2)/E, the material's share of 1/E*."""
        return (1.0 - self.poisson ** 2) / self.youngs_pa


_POSITIVE = ("density_kg_m3", "youngs_pa", "ref_size_m", "static_modal_mass_kg")


def _parse_material(name: str, raw: dict, path: Path, sources: dict) -> Material:
    where = f"{path}: materials.{name}"
    known = {f.name for f in fields(Material)} - {"name"}
    extra = set(raw) - known
    missing = {f.name for f in fields(Material) if f.name not in ("name", "source", "notes")} - set(raw)
    if extra or missing:
        raise ValueError(f"{where}: unexpected fields {sorted(extra)} / missing fields {sorted(missing)}")
    for key in _POSITIVE:
        if not float(raw[key]) > 0:
            raise ValueError(f"{where}.{key} must be > 0, got {raw[key]!r}")
    if not 0 <= float(raw["restitution"]) <= 1:
        raise ValueError(f"{where}.restitution must be in [0, 1], got {raw['restitution']!r}")
    if not 0 <= float(raw["poisson"]) < 0.5:
        raise ValueError(f"{where}.poisson must be in [0, 0.5), got {raw['poisson']!r}")
    modes = raw["modes"]
    if not modes or any(len(m) != 3 or not (m[0] > 0 and m[2] > 0) for m in modes):
        raise ValueError(f"{where}.modes must be a non-empty list of [freq_hz > 0, gain_db, rt60_s > 0]")
    for s in raw.get("source", ()):
        if s not in sources:
            raise ValueError(f"{where}.source names {s!r}, which is not in the file's 'sources'")
    if int(raw["voices"]) < 0:
        raise ValueError(f"{where}.voices must be >= 0, got {raw['voices']!r}")
    vals = {k: raw[k] for k in raw}
    vals["modes"] = tuple(tuple(float(x) for x in m) for m in modes)
    vals["source"] = tuple(raw.get("source", ()))
    vals["voices"] = int(raw["voices"])
    return Material(name=name, **vals)


@functools.lru_cache(maxsize=8)
def _load(path: str) -> dict:
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read material table {p}: {err}") from err
    if "materials" not in doc or "sources" not in doc:
        raise ValueError(f"{p}: expected top-level 'materials' and 'sources' fields")
    mats = {k: _parse_material(k, v, p, doc["sources"]) for k, v in doc["materials"].items()}
    pairs = {}
    for key, gain in doc.get("pair_gain_db", {}).items():
        names = key.split("+")
        if len(names) != 2 or any(x not in mats for x in names):
            raise ValueError(f"{p}: pair_gain_db key {key!r} must be 'material+material' with known materials")
        pairs[frozenset(names)] = float(gain)
    return {"materials": mats, "pairs": pairs}


def load_materials(path: Optional[str | Path] = None) -> dict[str, Material]:
    """Material name -> :class:`Material`, from ``assets/materials.json`` unless ``path`` is given."""
    return dict(_load(str(Path(path or MATERIALS_FILE).resolve()))["materials"])


def pair_gain_db(a: str, b: str, path: Optional[str | Path] = None) -> float:
    """Extra level (dB) of impacts between materials ``a`` and ``b`` (``pair_gain_db`` in the table)."""
    return _load(str(Path(path or MATERIALS_FILE).resolve()))["pairs"].get(frozenset((a, b)), 0.0)

