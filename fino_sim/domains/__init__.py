"""Domains: named, validated sets of ranges for everything the generator randomizes (``docs/domains.md``).

``load_domain("randomized")`` (a preset name), ``load_domain("my.toml")`` (a user file that starts from a
preset: ``base = "randomized"`` and fields to override), or a :class:`Domain` as is. :func:`draw_episode`
makes one episode's draws from the episode's ``domain`` rng stage.
"""
from __future__ import annotations

from pathlib import Path
from typing import Union

from .domain import TEXTURE_FAMILIES, Domain, DomainError, disjoint, field_names, outside
from .draws import draw_episode
from .presets import FAILURE, OUTSIDE_RANDOMIZED, PRESETS, RANDOMIZED, SHIFTED

DomainLike = Union[str, Path, Domain, dict, None]


def load_domain(spec: DomainLike = None) -> Domain:
    """The domain ``spec`` names: None (``failure``), a preset name, a ``.toml``/``.json`` file, a dict of
    fields (``Domain.to_dict()``, as ``dataset.json`` records it) or a :class:`Domain`."""
    if spec is None:
        return FAILURE
    if isinstance(spec, Domain):
        return spec
    if isinstance(spec, dict):
        return Domain.from_dict(spec, source=f"domain {spec.get('name', '<dict>')!r}")
    if isinstance(spec, (str, Path)):
        s = str(spec)
        if s in PRESETS:
            return PRESETS[s]
        p = Path(s).expanduser()
        if p.suffix.lower() in (".toml", ".json"):
            from .domain import load_file

            if not p.is_file():
                raise DomainError(f"{s}: no such domain file")
            return load_file(p, PRESETS)
        raise DomainError(f"unknown domain {s!r}; valid domains: {', '.join(PRESETS)}, or a .toml/.json file "
                          "that starts from one of them (base = \"randomized\")")
    raise DomainError(f"domain must be a preset name, a .toml/.json path or a Domain, got {type(spec).__name__}")


__all__ = ["Domain", "DomainError", "FAILURE", "OUTSIDE_RANDOMIZED", "PRESETS", "RANDOMIZED", "SHIFTED",
           "TEXTURE_FAMILIES", "disjoint", "draw_episode", "field_names", "load_domain", "outside"]
