"""Problem vectors (:data:`.layout.PROBLEM`) packed from their fields, many runs at once.

A run's fields go in as one *row*, the tuple :func:`problem_row` makes of them by name (Python
itself names a missing or unknown field). :func:`pack_rows` packs a list of rows with one numpy
operation per field rather than per run and field: the rows whose dimensions (n, m, d and the
rows of every counted section) agree become one matrix, a problem vector each of its rows.
:func:`pack_problem` is the one-run form. Integers are checked exact and every section is
fitted to its shape, with an error that names the field.

The module is Python only, outside the compiled loops' cache stamp (:mod:`._cache`).
"""

from __future__ import annotations

import functools
import itertools
import math
import operator

import numpy as np

from . import layout as L

_NAMES = tuple(f[0] for f in L._FIELDS)
_INTS = [(i, slot) for i, (_, kind, slot, _) in enumerate(L._FIELDS) if kind == "int"]
_BOOLS = [(i, slot) for i, (_, kind, slot, _) in enumerate(L._FIELDS) if kind == "bool"]
_FLOATS = [(i, slot) for i, (_, kind, slot, _) in enumerate(L._FIELDS) if kind == "float"]
_SECTIONS = [(i, f) for i, f in enumerate(L._FIELDS) if not isinstance(f[1], str)]
_COUNTED = [i for i, (_, _, _, rows) in _SECTIONS if rows is not None]
_DIMS = [L.H_N, L.H_M, L.H_D]
assert [name for name, _ in L.PROBLEM[:3]] == ["n", "m", "d"] and _INTS[:3] == list(enumerate(_DIMS))
_NUMBER_FIELDS = [j for j, _ in _INTS + _FLOATS]
_NUMBER_SLOTS = [slot for _, slot in _INTS + _FLOATS]

L._define(
    "problem_row",
    "def problem_row(*, " + ", ".join(_NAMES) + "):\n"
    '    """The fields of PROBLEM, by name, as the row pack_rows takes (a tuple in the table\'s\n'
    '    order). Generated from PROBLEM."""\n'
    "    return (" + ", ".join(_NAMES) + ",)\n",
    globals(),
)


def pack_problem(**fields) -> np.ndarray:
    """The problem vector of the fields of PROBLEM, by name: scalars as numbers, sections as
    arrays of their shapes (a counted section's rows as given)."""
    return pack_rows([problem_row(**fields)])[0]  # noqa: F821 (generated above)


class _Ragged(Exception):
    """Rows of one batch that differ in a dimension (they are packed in groups)."""


def _exact_int(name: str, value) -> float:
    x = _float(name, value)
    if not (math.isfinite(x) and x == int(x) and abs(x) < 2**53):
        raise ValueError(f"{name}: {value!r} is not an integer a float holds exactly")
    return x


def _exact_ints(name: str, col) -> np.ndarray:
    """A column of integer fields as exact floats (the first that is not one is named)."""
    try:
        a = np.array(col, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        a = None
    if a is None or a.ndim != 1 or not _all_exact(a):
        return np.array([_exact_int(name, v) for v in col])
    return a


def _all_exact(a: np.ndarray) -> bool:
    """Whether every entry is an integer a float holds exactly (as _exact_int checks one)."""
    return bool(np.all(np.isfinite(a) & (a == np.trunc(a)) & (np.abs(a) < 2.0**53)))


def _float(name: str, value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {value!r} is not a number") from None


def _floats(name: str, col) -> np.ndarray:
    """A column of float fields (NaN only where a value is NaN: numpy reads None as NaN)."""
    try:
        a = np.array(col, dtype=np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.ndim != 1 or np.isnan(a).any():
        return np.array([_float(name, v) for v in col])
    return a


@functools.lru_cache(maxsize=64)
def _shapes(n: int, m: int, d: int) -> tuple:
    """Each section's shape for these dimensions ("*" as -1)."""
    dims = {"n": n, "m": m, "d": d}
    return tuple(
        tuple(-1 if x == "*" else (eval(x, vars(L), dims) if isinstance(x, str) else x) for x in f[1])
        for _, f in _SECTIONS
    )


def _fit(name: str, a: np.ndarray, want: tuple) -> np.ndarray:
    try:
        return a.reshape(want)
    except ValueError:
        shape = dict(L.PROBLEM)[name]
        raise ValueError(f"{name}: shape {a.shape} does not fit {shape} = {want}") from None


def _section(name: str, col, want: tuple) -> np.ndarray:
    """A section's column, (rows, *shape): the values as they are where they all have the shape,
    else each fitted to it (one conversion where every row holds the same object)."""
    first = col[0]
    if len(col) > 1 and all(map(operator.is_, col, itertools.repeat(first))):
        one = _section(name, col[:1], want)
        return np.broadcast_to(one, (len(col), *one.shape[1:]))
    try:
        a = np.asarray(col, dtype=np.float64)
    except ValueError:  # the values differ in shape
        a = None
    if a is not None and a.ndim == len(want) + 1:
        if all(w < 0 or w == s for w, s in zip(want, a.shape[1:], strict=True)):
            return a
    fitted = [_fit(name, np.asarray(v, dtype=np.float64), want) for v in col]
    try:
        return np.stack(fitted)
    except ValueError:
        raise _Ragged from None


def pack_rows(rows) -> list[np.ndarray]:
    """The problem vectors of these rows (:func:`problem_row`), in order: rows with equal
    dimensions packed together, each vector a row of their matrix."""
    rows = list(rows)
    if not rows:
        return []
    for row in rows:
        if len(row) != len(_NAMES):
            raise ValueError(f"a problem row has {len(_NAMES)} fields ({', '.join(_NAMES)}), got {len(row)}")
    try:
        return _pack(rows)
    except _Ragged:
        pass
    groups: dict[tuple, list[int]] = {}
    for i, row in enumerate(rows):
        sizes = tuple(_exact_int(_NAMES[j], row[j]) for j, _ in _INTS[:3])
        key = sizes + tuple(np.size(row[j]) for j in _COUNTED)
        groups.setdefault(key, []).append(i)
    out: list = [None] * len(rows)
    for idx in groups.values():
        for i, vec in zip(idx, _pack([rows[i] for i in idx]), strict=True):
            out[i] = vec
    return out


def _pack(rows) -> list[np.ndarray]:
    """pack_rows for rows of equal dimensions (else _Ragged)."""
    cols = list(zip(*rows, strict=True))
    head = np.zeros((len(rows), L.N_HEADER))
    try:  # every number at once; the columns one by one where some value is not a plain number
        numbers = np.array([cols[j] for j in _NUMBER_FIELDS], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        numbers = None
    if numbers is not None and numbers.ndim == 2:
        if not _all_exact(numbers[: len(_INTS)]) or np.isnan(numbers[len(_INTS) :]).any():
            numbers = None  # (and None reads as NaN)
    if numbers is not None and numbers.ndim == 2:
        head[:, _NUMBER_SLOTS] = numbers.T
    else:
        for j, slot in _INTS:
            head[:, slot] = _exact_ints(_NAMES[j], cols[j])
        for j, slot in _FLOATS:
            head[:, slot] = _floats(_NAMES[j], cols[j])
    for j, slot in _BOOLS:
        head[:, slot] = [1.0 if v else 0.0 for v in cols[j]]
    dims = head[:, _DIMS]
    if not np.all(dims == dims[0]):
        raise _Ragged
    parts, o = [head], L.N_HEADER
    for (j, (name, _, slot, rows_slot)), want in zip(
        _SECTIONS, _shapes(*(int(x) for x in dims[0])), strict=True
    ):
        a = _section(name, cols[j], want)
        head[:, slot] = o
        o += a[0].size
        if rows_slot is not None:
            head[:, rows_slot] = a.shape[1]
        parts.append(a.reshape(len(rows), -1))
    return list(np.concatenate(parts, axis=1))
