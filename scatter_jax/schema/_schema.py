"""Reading a JSON document with checks: every error names the key path (`media[0].phase.g: ...`).

`Section` wraps one JSON object; its getters check type, finiteness and range, fill defaults, and record
the normalised value, so that after parsing `section.normalised` is the document with every default in.
`finish()` rejects keys nobody asked for, with a suggestion of the near one.
"""

from __future__ import annotations

import difflib
import math
import os
import re
from typing import Any

import numpy as np


class SceneError(ValueError):
    """Bad scene input: the message is one line that names the key path and the problem."""


REQUIRED = object()


def _is_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def describe(value) -> str:
    text = repr(value) if isinstance(value, str) else str(value).replace("'", '"')
    return text if len(text) < 60 else text[:57] + "..."


class Section:
    def __init__(self, data: Any, path: str, dtype=None, base_dir=None):
        if not isinstance(data, dict):
            raise SceneError(f"{path or 'scene'}: expected an object, got {describe(data)}")
        self.data = data
        self.path = path
        self.dtype = dtype  # the precision of the arrays the scene builds from this section
        # The folder that relative file paths in the scene (`array`'s .npy files) are relative to: the scene
        # file's; None (a scene given as a dict) means the working directory.
        self.base_dir = base_dir
        self.normalised: dict = {}
        self._seen: set[str] = set()

    def key_path(self, key) -> str:
        return f"{self.path}.{key}" if self.path else str(key)

    def error(self, key, message) -> SceneError:
        return SceneError(f"{self.key_path(key)}: {message}")

    def raw(self, key, default=REQUIRED):
        self._seen.add(key)
        if key not in self.data:
            if default is REQUIRED:
                raise self.error(key, "is required")
            return default
        return self.data[key]

    def number(self, key, default=REQUIRED, lo=None, hi=None, lo_open=False, hi_open=False,
               integer=False, allow_inf=False):
        value = self.raw(key, default)
        value = self._check_number(key, value, lo, hi, lo_open, hi_open, integer, allow_inf)
        self.normalised[key] = None if (allow_inf and math.isinf(value)) else value
        return value

    def _check_number(self, key, value, lo, hi, lo_open, hi_open, integer, allow_inf):
        if allow_inf and value is None:
            return math.inf
        if integer:
            if not isinstance(value, int) or isinstance(value, bool):
                if _is_number(value) and float(value).is_integer():
                    value = int(value)
                else:
                    raise self.error(key, f"expected an integer, got {describe(value)}")
        elif not _is_number(value):
            raise self.error(key, f"expected a number, got {describe(value)}")
        try:
            as_float = float(value)
        except OverflowError:  # a JSON integer beyond any float
            raise self.error(key, f"{describe(value)} is too large") from None
        if not math.isfinite(as_float):
            raise self.error(key, f"{value} is not finite")
        self._check_representable(key, as_float, strictly_positive=bool(lo_open and lo == 0))
        bad_lo = lo is not None and (value <= lo if lo_open else value < lo)
        bad_hi = hi is not None and (value >= hi if hi_open else value > hi)
        if bad_lo or bad_hi:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            lo_text = "-inf" if lo is None else f"{lo:g}"
            hi_text = "inf" if hi is None else f"{hi:g}"
            raise self.error(key, f"{describe(value)} is outside {left}{lo_text}, {hi_text}{right}")
        return value

    def _check_representable(self, key, value: float, strictly_positive=False):
        """Refuse numbers that the scene's arrays cannot hold: beyond the dtype's range (inf), or, for a
        quantity that must be > 0 (a scale height, a range), so small that it flushes to 0 and divides by it."""
        if self.dtype is None:
            return
        info = np.finfo(np.dtype(self.dtype))
        if abs(value) > float(info.max):  # a Python float: comparing with the np.float32 would cast to it
            raise self.error(key, f"{value:g} exceeds {info.dtype}'s range (render in float64)")
        if strictly_positive and 0 < value < float(info.tiny):
            raise self.error(key, f"{value:g} is below {info.dtype}'s smallest normal number")

    def vector3(self, key, default=REQUIRED, nonzero=False):
        """A list of 3 numbers; `nonzero`: a direction, whose length must be well above 0."""
        value = self.raw(key, default)
        if not (isinstance(value, list) and len(value) == 3):
            raise self.error(key, f"expected a list of 3 numbers, got {describe(value)}")
        for i, x in enumerate(value):
            if not _is_number(x):
                raise self.error(key, f"element {i} is {describe(x)}, expected a number")
            self._check_number(f"{key}[{i}]", x, None, None, False, False, False, False)
        value = [float(x) for x in value]
        if nonzero and not math.hypot(*value) > 1e-12:
            raise self.error(key, "must not be the zero vector (its length is below 1e-12)"
                             if any(value) else "must not be the zero vector")
        self.normalised[key] = value
        return value

    def colour(self, key, default=REQUIRED, lo=0.0, hi=None):
        """A number (grey) or [r, g, b]; returns a list of 3 floats."""
        value = self.raw(key, default)
        values = [value] * 3 if _is_number(value) else value
        if not (isinstance(values, list) and len(values) == 3):
            raise self.error(key, f"expected a number or a list [r, g, b], got {describe(value)}")
        out = []
        for i, x in enumerate(values):
            where = key if _is_number(value) else f"{key}[{i}]"
            out.append(float(self._check_number(where, x, lo, hi, False, False, False, False)))
        self.normalised[key] = value if _is_number(value) else out
        return out

    def boolean(self, key, default=REQUIRED):
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {describe(value)}")
        self.normalised[key] = value
        return value

    def choice(self, key, choices, default=REQUIRED):
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.error(key, f"expected one of {', '.join(map(repr, choices))}, got {describe(value)}")
        if value not in choices:
            near = difflib.get_close_matches(value, choices, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise self.error(key, f"{value!r} is not one of {', '.join(map(repr, choices))}{hint}")
        self.normalised[key] = value
        return value

    def section(self, key, default=REQUIRED, nullable=False) -> "Section | None":
        value = self.raw(key, default)
        if value is None and nullable:
            self.normalised[key] = None
            return None
        sub = Section(value, self.key_path(key), self.dtype, self.base_dir)
        self.normalised[key] = sub.normalised
        return sub

    def items(self, key, default=REQUIRED, min_length=0) -> list["Section"]:
        value = self.raw(key, default)
        if not isinstance(value, list):
            raise self.error(key, f"expected a list, got {describe(value)}")
        if len(value) < min_length:
            raise self.error(key, f"needs at least {min_length} entr{'y' if min_length == 1 else 'ies'}")
        subs = [Section(v, f"{self.key_path(key)}[{i}]", self.dtype, self.base_dir)
                for i, v in enumerate(value)]
        self.normalised[key] = [s.normalised for s in subs]
        return subs

    def array(self, key, default=REQUIRED, ndim=None, lo=None) -> np.ndarray:
        """A numeric array (float64): an inline nested list, or the path of a `.npy` file relative to the
        scene file's folder (`base_dir`). `ndim`: the required number of dimensions; every element must be
        finite and ≥ `lo`. The normalised document keeps the value as given (the path, or the list)."""
        value = self.raw(key, default)
        if isinstance(value, str):
            path = value if self.base_dir is None else os.path.join(self.base_dir, value)
            try:
                loaded = np.load(path, allow_pickle=False)
            except OSError as e:
                raise self.error(key, f"cannot read {value!r} ({e.strerror or e})") from None
            except ValueError:  # not a .npy file, or one holding Python objects
                raise self.error(key, f"{value!r} is not a numeric .npy file") from None
            if not isinstance(loaded, np.ndarray):
                raise self.error(key, f"{value!r} holds several arrays (an .npz); save one with np.save")
        elif isinstance(value, list):
            try:
                loaded = np.array(value)
            except ValueError:
                raise self.error(key, "is a ragged nested list (every row must have the same length)") from None
        else:
            raise self.error(key, f"expected a nested list of numbers or a .npy path, got {describe(value)}")
        if loaded.dtype.kind not in "iuf" or loaded.dtype == np.bool_:
            raise self.error(key, f"expected numbers, got an array of {loaded.dtype}")
        if ndim is not None and loaded.ndim != ndim:
            raise self.error(key, f"expected a {ndim}-dimensional array, got shape {tuple(loaded.shape)}")
        if loaded.size == 0:
            raise self.error(key, f"is empty (shape {tuple(loaded.shape)})")
        array = loaded.astype(np.float64)
        bad = ~np.isfinite(array) if lo is None else ~(np.isfinite(array) & (array >= lo))
        if bad.any():
            index = tuple(int(i) for i in np.argwhere(bad)[0])
            where = f"element [{','.join(map(str, index))}]"
            reason = "is not finite" if not np.isfinite(array[index]) else f"is below {lo:g}"
            raise self.error(key, f"{where} = {array[index]:g} {reason}")
        self._check_representable(key, float(np.max(np.abs(array))))
        self.normalised[key] = value
        return array

    def finish(self):
        for key in self.data:
            if key not in self._seen:
                near = difflib.get_close_matches(str(key), sorted(self._seen), n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else ""
                raise self.error(key, f"unknown key{hint}")


_TOKEN = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)?((?:\[\d+\])*)$")


def split_key_path(path: str) -> list:
    """`media[0].phase.g` → ['media', 0, 'phase', 'g']; a list index may also be written `media.0.phase.g`."""
    parts: list = []
    for position, token in enumerate(path.split(".")):
        if position > 0 and re.fullmatch("[0-9]+", token):
            parts.append(int(token))
            continue
        match = _TOKEN.match(token)
        if not token or not match or not (match.group(1) or match.group(2)):
            raise SceneError(f"{path}: malformed key path")
        if match.group(1):
            parts.append(match.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", match.group(2)))
    return parts


def join_key_path(parts) -> str:
    """['media', 0, 'phase'] → `media[0].phase`."""
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else part)
    return text


def set_key_path(document: dict, path: str, value) -> None:
    """Set `document[path] = value` for a key path; the last key may be new, the ones before must exist."""
    parts = split_key_path(path)
    node = document
    for i, part in enumerate(parts[:-1]):
        where = join_key_path(parts[: i + 1])
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            raise SceneError(f"{where}: no such key in the scene") from None
    last = parts[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise SceneError(f"{path}: no such index in the scene")
    elif not isinstance(node, dict):
        raise SceneError(f"{path}: parent is not an object")
    node[last] = value
