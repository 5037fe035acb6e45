"""Annotation files: the one parser that the reader, ``fino-sim stats`` and ``fino-sim show`` use.

Labels live in ``imgs_awb/<action>/annotation.txt`` inside a dataset, or in the files released with
FAILURE (``<action>_annotation.txt``, a folder of five). Columns are ``name,label`` (the released files)
or ``name,label,start`` (generated data; ``start`` is the failure onset in seconds on the frame clock,
-1 on success). ``label`` is 1 for failure, 0 for success.

``name`` takes two forms: ``<bag>`` (the released files: ``12``) and ``<bag>_<suffix>``
(``12_1030328257``). The second is what the reference FINO-Net training code parses: it splits the
column on ``"_"`` and takes ``int()`` of the first part; ``fino-sim generate`` writes the episode's seed
as the suffix. Everything is keyed by the bag number (the bag's folder is that number); the name is
kept as written.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from . import layout as L

__all__ = ["DatasetError", "AnnotationRow", "bag_of", "annotation_name", "read_annotation", "parse_annotation",
           "released_annotation_path", "find_annotation_files", "lookup"]

HEADERS = (("name", "label"), ("name", "label", "start"))
#: ``<bag>`` or ``<bag>_<suffix>``: digits, then optionally "_" and a suffix without spaces.
_NAME = re.compile(r"(\d+)(?:_(\S+))?")
#: The released files' names: ``<action>_annotation.txt``.
RELEASED_SUFFIX = "_annotation.txt"


class DatasetError(ValueError):
    """A dataset file is missing or not what the layout expects; the message names the file."""


def read_text(path: Path, what: str) -> str:
    """A file's UTF-8 text (a BOM is dropped); any problem is a DatasetError naming the file."""
    try:
        return Path(path).read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise DatasetError(f"missing {what} {path}") from None
    except UnicodeDecodeError as e:
        raise DatasetError(f"{what} {path} is not UTF-8 text ({e})") from None
    except OSError as e:
        raise DatasetError(f"cannot read {what} {path}: {e}") from None


def bag_of(name: str) -> Optional[str]:
    """The bag number of an annotation name (``"12"`` and ``"12_345"`` -> ``"12"``), None if it is neither form.

    The number is written without leading zeros (``int()`` of it, as the reference code takes it).
    """
    m = _NAME.fullmatch(str(name).strip())
    return None if m is None else str(int(m.group(1)))


def annotation_name(bag: int, suffix) -> str:
    """``<bag>_<suffix>``, the name the reference code parses (``fino-sim generate``: the episode seed)."""
    name = f"{int(bag)}_{suffix}"
    if bag_of(name) != str(int(bag)) or "," in name:
        raise ValueError(f"annotation suffix {suffix!r} must be non-empty text without spaces or commas")
    return name


@dataclass(frozen=True)
class AnnotationRow:
    name: str                  # as written: "<bag>" or "<bag>_<suffix>"
    label: int                 # 1 failure, 0 success
    start: Optional[float]     # failure onset in s (frame clock); None when the file has no start column
    line: int                  # 1-based line number in the file

    @property
    def bag(self) -> str:
        """The bag number (its folder's name), e.g. ``"12"`` for ``12`` and for ``12_345``."""
        return bag_of(self.name)


def _parse_row(path: Path, n: int, cols: list[str], header: tuple) -> AnnotationRow:
    where = f"{path}: line {n}"
    if len(cols) != len(header):
        raise DatasetError(f"{where}: {len(cols)} column(s) {','.join(cols)!r}; "
                           f"expected {len(header)} ({','.join(header)})")
    name, label = cols[0], cols[1]
    if bag_of(name) is None:
        raise DatasetError(f"{where}: name {name!r}; expected a bag number (12) or <bag>_<suffix> (12_345)")
    bag = bag_of(name)
    if label not in ("0", "1"):
        raise DatasetError(f"{where}: bag {bag}: label {label!r}; expected 0 (success) or 1 (failure)")
    start = None
    if len(header) == 3:
        try:
            start = float(cols[2])
        except ValueError:
            raise DatasetError(f"{where}: bag {bag}: start {cols[2]!r}; "
                               "expected a time in seconds (-1 on success)") from None
        if not math.isfinite(start):
            raise DatasetError(f"{where}: bag {bag}: start {cols[2]!r}; expected a finite time in seconds")
    return AnnotationRow(name=name, label=int(label), start=start, line=n)


def read_annotation(path) -> tuple[list[AnnotationRow], list[tuple[str, str]]]:
    """Rows of an annotation file and the (bag or 'line N', message) of every bad row.

    Accepts ``name,label`` (the released files) and ``name,label,start``, names ``<bag>`` and
    ``<bag>_<suffix>``; blank lines (some released files end with one), surrounding spaces and CRLF
    endings are ignored. Two rows of one bag (whatever their suffixes) are both dropped and reported: which
    one is right is unknown. A missing file or a bad header raises :class:`DatasetError`.
    """
    path = Path(path)
    lines = read_text(path, "annotation file").splitlines()
    numbered = [(i + 1, ln.strip()) for i, ln in enumerate(lines) if ln.strip()]
    if not numbered:
        raise DatasetError(f"annotation file {path} is empty; "
                           "expected a 'name,label[,start]' header and one row per bag")
    n0, head = numbered[0]
    header = tuple(c.strip() for c in head.split(","))
    if header not in HEADERS:
        raise DatasetError(f"{path}: line {n0}: header {head!r}; expected 'name,label' or 'name,label,start'")
    rows, errors = [], []
    for n, text in numbered[1:]:
        cols = [c.strip() for c in text.split(",")]
        try:
            rows.append(_parse_row(path, n, cols, header))
        except DatasetError as e:
            errors.append((bag_of(cols[0]) or f"line {n}", str(e)))
    by_bag: dict[str, list[AnnotationRow]] = {}
    for r in rows:
        by_bag.setdefault(r.bag, []).append(r)
    twice = {bag: rs for bag, rs in by_bag.items() if len(rs) > 1}
    for bag, rs in twice.items():
        names = ", ".join(r.name for r in rs)
        numbers = ", ".join(str(r.line) for r in rs)
        errors.append((bag, f"{path}: lines {numbers}: bag {bag} is annotated {len(rs)} times ({names}); "
                            "expected one row per bag"))
    return [r for r in rows if r.bag not in twice], errors


def parse_annotation(path) -> list[AnnotationRow]:
    """Strict :func:`read_annotation`: the first bad row raises."""
    rows, errors = read_annotation(path)
    if errors:
        raise DatasetError(errors[0][1])
    return rows


def released_annotation_path(folder, action: str) -> Path:
    """``<folder>/<action>_annotation.txt``, as the released label files are named."""
    return Path(folder) / f"{action}{RELEASED_SUFFIX}"


def find_annotation_files(root, annotations=None) -> dict[str, Path]:
    """action -> annotation file, for every action that has one.

    ``annotations`` (a folder of released ``<action>_annotation.txt`` files) wins when given. Otherwise
    ``imgs_awb/<action>/annotation.txt`` in ``root``, or, for an action without one, a released file
    ``<root>/<action>_annotation.txt`` (so the released files' folder itself can be described).
    """
    root, out = Path(root), {}
    for action in L.ACTIONS:
        candidates = ([released_annotation_path(annotations, action)] if annotations is not None
                      else [L.annotation_path(root, action), released_annotation_path(root, action)])
        for path in candidates:
            if path.is_file():
                out[action] = path
                break
    return out


def lookup(root, action: str, bag, annotations=None) -> Optional[AnnotationRow]:
    """The row of one bag (by its number), or None without an annotation file or row.

    A bad row of this bag raises :class:`DatasetError`; bad rows of other bags are not this bag's concern.
    """
    path = find_annotation_files(root, annotations).get(action)
    if path is None:
        return None
    want = bag_of(str(bag))
    rows, errors = read_annotation(path)
    for key, message in errors:
        if key == want:
            raise DatasetError(message)
    return next((r for r in rows if r.bag == want), None)
