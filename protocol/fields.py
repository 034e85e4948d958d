"""Field validators: each checks a Python value, and converts it to and from its wire form.

`check(value, where)` returns the normalised value (plain `int`/`float`/`str`/`tuple`, or a
read-only float64 array) or raises ProtocolError; messages call it for every field when built.
`from_wire(raw, where)` only undoes the wire form (the message's check follows);
`to_wire(value)` is its inverse.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

import numpy as np

from protocol.errors import ProtocolError

MAX_ID = 1023
"""Agent ids are integers in 0..MAX_ID."""
UNIT_TOL = 1e-3
"""Allowed |norm - 1| of unit vectors (bearings) and quaternions."""
_WIRE_FLOAT = np.dtype("<f8")
"""The wire's float: little-endian float64."""
SMALL_ARRAY = 64
"""Arrays of at most this many values are checked on Python floats (Array._check_small)."""
_EMPTY_ARRAYS: dict[tuple[int, ...], np.ndarray] = {}


def _empty_array(shape: tuple[int, ...]) -> np.ndarray:
    """One shared read-only empty float64 array per shape ((0,) or (0, width))."""
    if shape not in _EMPTY_ARRAYS:
        empty = np.zeros(shape)
        empty.setflags(write=False)
        _EMPTY_ARRAYS[shape] = empty
    return _EMPTY_ARRAYS[shape]


class Spec:
    """Base: the wire form is the value itself."""

    def check(self, value: Any, where: str) -> Any:
        raise NotImplementedError

    def from_wire(self, raw: Any, where: str) -> Any:
        return raw

    def to_wire(self, value: Any) -> Any:
        return value

    def adopt(self, value: Any) -> Any:
        """The value normalised as check() would return a valid one, without checking it:
        Message.trusted's one call per field. Here, a spec without its own: checked."""
        return self.check(value, f"{type(self).__name__}.adopt")

    def decode(self, raw: Any, where: str) -> Any:
        """check(from_wire(raw)), the decoder's one call per field: here from_wire is the
        identity; a spec with another wire form (Array) overrides both."""
        return self.check(raw, where)


@dataclass(frozen=True)
class Float(Spec):
    """A finite float in [lo, hi]; `unknown` (e.g. -1.0) is also allowed when given."""

    lo: float = -math.inf
    hi: float = math.inf
    unknown: float | None = None

    def decode(self, raw: Any, where: str) -> float:
        """check(), in one call for a finite float in [lo, hi] (x - x is 0.0 only for a
        finite x); anything else goes through check() and its error."""
        if type(raw) is float and self.lo <= raw <= self.hi and raw - raw == 0.0:
            return raw
        return self.check(raw, where)

    def check(self, value: Any, where: str) -> float:
        if type(value) is float:  # the common case, without the ABC check below
            return self._in_range(value, where)
        if isinstance(value, bool) or not isinstance(value, Real):
            raise ProtocolError(f"{where}: expected a number, got {type(value).__name__}")
        return self._in_range(float(value), where)

    def adopt(self, value: Any) -> float:
        return float(value)

    def _in_range(self, x: float, where: str) -> float:
        if not math.isfinite(x):
            raise ProtocolError(f"{where}: not finite ({x})")
        if x == self.unknown:
            return x
        if not self.lo <= x <= self.hi:
            raise ProtocolError(f"{where}: {x} outside [{self.lo}, {self.hi}]")
        return x


@dataclass(frozen=True)
class Int(Spec):
    """An integer in [lo, hi] (bools are rejected)."""

    lo: int = 0
    hi: int = 2**63 - 1

    def decode(self, raw: Any, where: str) -> int:
        """check(), in one call for an int in range; anything else through check()."""
        if type(raw) is int and self.lo <= raw <= self.hi:
            return raw
        return self.check(raw, where)

    def check(self, value: Any, where: str) -> int:
        if type(value) is int:  # the common case, without the ABC check below
            if not self.lo <= value <= self.hi:
                raise ProtocolError(f"{where}: {value} outside [{self.lo}, {self.hi}]")
            return value
        if isinstance(value, bool) or not isinstance(value, Integral):
            raise ProtocolError(f"{where}: expected an integer, got {type(value).__name__}")
        n = int(value)
        if not self.lo <= n <= self.hi:
            raise ProtocolError(f"{where}: {n} outside [{self.lo}, {self.hi}]")
        return n

    def adopt(self, value: Any) -> int:
        return int(value)


ID = Int(0, MAX_ID)
_DIM = Int(0, 1024)
"""An array dimension on the wire (Array._check_shape then applies max_rows)."""


@dataclass(frozen=True)
class Bool(Spec):
    def check(self, value: Any, where: str) -> bool:
        if not isinstance(value, bool | np.bool_):
            raise ProtocolError(f"{where}: expected a bool, got {type(value).__name__}")
        return bool(value)

    def adopt(self, value: Any) -> bool:
        return bool(value)


@dataclass(frozen=True)
class Str(Spec):
    """A string of at most max_len characters, optionally one of `choices`."""

    max_len: int = 64
    choices: frozenset[str] | None = None
    min_len: int = 0

    def check(self, value: Any, where: str) -> str:
        if not isinstance(value, str):
            raise ProtocolError(f"{where}: expected a string, got {type(value).__name__}")
        if not self.min_len <= len(value) <= self.max_len:
            raise ProtocolError(f"{where}: length {len(value)} outside "
                                f"[{self.min_len}, {self.max_len}]")
        if self.choices is not None and value not in self.choices:
            raise ProtocolError(f"{where}: {value[:32]!r} not one of {sorted(self.choices)}")
        if not value.isprintable():
            raise ProtocolError(f"{where}: contains non-printable characters")
        return value

    def adopt(self, value: Any) -> str:
        return str(value)


@dataclass(frozen=True)
class Ids(Spec):
    """A tuple of distinct agent ids, at most max_len of them; a list on the wire."""

    max_len: int = 64

    def check(self, value: Any, where: str) -> tuple[int, ...]:
        if not isinstance(value, list | tuple | np.ndarray):
            raise ProtocolError(f"{where}: expected a list of ids, got {type(value).__name__}")
        if len(value) > self.max_len:
            raise ProtocolError(f"{where}: {len(value)} ids, at most {self.max_len}")
        ids = tuple(value)
        if not all(type(v) is int and 0 <= v <= MAX_ID for v in ids):  # the slow path
            ids = tuple(ID.check(v, f"{where}[{k}]") for k, v in enumerate(value))  # names it
        if len(set(ids)) != len(ids):
            raise ProtocolError(f"{where}: duplicate ids")
        return ids

    def adopt(self, value: Any) -> tuple[int, ...]:
        return tuple(value)

    def to_wire(self, value: tuple[int, ...]) -> list[int]:
        return list(value)


@dataclass(frozen=True)
class Edges(Spec):
    """A tuple of distinct directed (i, j) id pairs, i != j; a list of [i, j] on the wire."""

    max_len: int = 1024

    def check(self, value: Any, where: str) -> tuple[tuple[int, int], ...]:
        if not isinstance(value, list | tuple | np.ndarray):
            raise ProtocolError(f"{where}: expected a list of edges, got {type(value).__name__}")
        if len(value) > self.max_len:
            raise ProtocolError(f"{where}: {len(value)} edges, at most {self.max_len}")
        edges = []
        for k, pair in enumerate(value):
            if not isinstance(pair, list | tuple | np.ndarray) or len(pair) != 2:
                raise ProtocolError(f"{where}[{k}]: expected a pair of ids")
            i, j = ID.check(pair[0], f"{where}[{k}][0]"), ID.check(pair[1], f"{where}[{k}][1]")
            if i == j:
                raise ProtocolError(f"{where}[{k}]: self edge ({i}, {j})")
            edges.append((i, j))
        if len(set(edges)) != len(edges):
            raise ProtocolError(f"{where}: duplicate edges")
        return tuple(edges)

    def to_wire(self, value: tuple[tuple[int, int], ...]) -> list[list[int]]:
        return [[i, j] for i, j in value]


@dataclass(frozen=True)
class FloatMap(Spec):
    """A dict str -> finite float (at most max_len entries, keys at most 32 characters)."""

    value: Float = Float()
    max_len: int = 32

    def check(self, value: Any, where: str) -> dict[str, float]:
        if not isinstance(value, dict):
            raise ProtocolError(f"{where}: expected a map, got {type(value).__name__}")
        if len(value) > self.max_len:
            raise ProtocolError(f"{where}: {len(value)} entries, at most {self.max_len}")
        key = Str(32, min_len=1)
        return {key.check(k, f"{where} key"): self.value.check(v, f"{where}[{k!r}]")
                for k, v in value.items()}

    def to_wire(self, value: dict[str, float]) -> dict[str, float]:
        return dict(value)


@dataclass(frozen=True)
class Array(Spec):
    """A float64 array of `shape` (None = any length up to max_rows), finite, |x| <= limit.

    With unit=True every row (or the vector) has norm 1 within UNIT_TOL. On the wire:
    {"shape": [d0, ...], "data": <bin: little-endian float64, C order>}.
    """

    shape: tuple[int | None, ...]
    limit: float = 1e6
    unit: bool = False
    max_rows: int = 64
    lo: float | None = None

    def check(self, value: Any, where: str) -> np.ndarray:
        if type(value) is np.ndarray and value.size == 0 and not value.flags.writeable \
                and list(value.shape) == self._wire_dims(0):
            return value  # an optional field's read-only empty default: nothing to check
        if isinstance(value, str | bytes | dict):
            raise ProtocolError(f"{where}: expected an array, got {type(value).__name__}")
        try:
            arr = np.array(value, dtype=np.float64)
        except Exception as exc:  # ragged lists, objects, strings...
            raise ProtocolError(f"{where}: not a float array ({type(exc).__name__})") from None
        if 0 < arr.size <= SMALL_ARRAY and list(arr.shape) == self._wire_dims(8 * arr.size) \
                and self._small_ok(arr.ravel().tolist(), arr.shape[-1]):
            arr.setflags(write=False)  # a valid small array (decode's one pass)
            return arr
        return self._checked(arr, where)

    def adopt(self, value: Any) -> np.ndarray:
        arr = np.array(value, dtype=np.float64)
        if arr.size == 0 and len(self.shape) > 1:  # [] for no rows: (0, 3), as checked
            arr = arr.reshape(0, *(d or 0 for d in self.shape[1:]))
        arr.setflags(write=False)
        return arr

    def _checked(self, arr: np.ndarray, where: str) -> np.ndarray:
        """The checks of a float64 array this spec owns; it is made read-only."""
        self._check_shape(arr.shape, where)
        return self._check_values(arr, where)

    def _check_values(self, arr: np.ndarray, where: str) -> np.ndarray:
        if 0 < arr.size <= SMALL_ARRAY:
            self._check_small(arr, where)
        elif arr.size:
            self._check_large(arr, where)
        arr.setflags(write=False)
        return arr

    def decode(self, raw: Any, where: str) -> np.ndarray:
        """from_wire (which checks the shape) and the value checks, on the received bytes'
        own read-only view (no copy: the bytes object is immutable and belongs to the
        decoded message).

        A well-formed small array (the per-step messages') takes one pass: its shape is
        the one its byte count gives under this spec (_wire_dims), its values are checked
        as the floats struct unpacks; anything else, or a value that fails, goes the long
        way (from_wire, _check_values), which says what is wrong."""
        if type(raw) is dict and len(raw) == 2:
            shape, data = raw.get("shape"), raw.get("data")
            if type(data) is bytes and type(shape) is list and shape \
                    and type(shape[0]) is int and shape == self._wire_dims(len(data)):
                size = len(data) >> 3
                if size == 0:  # an optional field left empty: nothing to check
                    return _empty_array(tuple(shape))
                if size <= SMALL_ARRAY and self._small_ok(
                        struct.unpack(f"<{size}d", data), shape[-1]):
                    flat = np.frombuffer(data, dtype=_WIRE_FLOAT)
                    return flat if len(shape) == 1 else flat.reshape(shape)
        return self._check_values(self.from_wire(raw, where), where)

    def _wire_dims(self, nbytes: int) -> list[int] | None:
        """The shape (a list, as on the wire) of a valid array of nbytes under this spec,
        or None: the fast path's shape check (only the first dimension may be free)."""
        want = self.shape
        width = want[1] if len(want) == 2 else 1
        if not width:  # a free or empty second dimension: the long way
            return None
        rows, extra = divmod(nbytes, 8 * width)
        if extra or (want[0] is None and rows > self.max_rows) \
                or (want[0] is not None and rows != want[0]):
            return None
        return [rows] if len(want) == 1 else [rows, width]

    def _small_ok(self, flat: Sequence[float], width: int) -> bool:
        """_check_small's checks as a yes/no, on the values (a row is `width` of them)."""
        if not math.isfinite(sum(flat)) or max(map(abs, flat)) > self.limit:
            return False
        if self.lo is not None and min(flat) < self.lo:
            return False
        if self.unit:
            hypot = math.hypot
            if width == 3:
                it = iter(flat)
                return all(abs(hypot(x, y, z) - 1.0) <= UNIT_TOL for x, y, z in zip(it, it, it))
            return all(abs(hypot(*flat[k:k + width]) - 1.0) <= UNIT_TOL
                       for k in range(0, len(flat), width))
        return True

    def _check_large(self, arr: np.ndarray, where: str) -> None:
        if not float(np.max(np.abs(arr))) <= self.limit:  # NaN fails too
            if not np.all(np.isfinite(arr)):
                raise ProtocolError(f"{where}: contains NaN or inf")
            raise ProtocolError(f"{where}: magnitude above {self.limit}")
        if self.lo is not None and float(np.min(arr)) < self.lo:
            raise ProtocolError(f"{where}: value below {self.lo}")
        if self.unit:
            norms = np.linalg.norm(arr, axis=-1)
            worst = float(np.max(np.abs(norms - 1.0)))
            if worst > UNIT_TOL:
                raise ProtocolError(f"{where}: not unit (|norm - 1| = {worst:.3g})")

    def _check_small(self, arr: np.ndarray, where: str) -> None:
        """_check_large's checks on floats: the per-step messages' arrays are a few values,
        where numpy's reductions cost more than the arithmetic. The sum is finite exactly
        when every value is (a NaN or an inf propagates; finite values within the limit
        cannot overflow)."""
        flat = arr.ravel().tolist()
        if not math.isfinite(sum(flat)) and not all(map(math.isfinite, flat)):
            raise ProtocolError(f"{where}: contains NaN or inf")
        if max(map(abs, flat)) > self.limit:
            raise ProtocolError(f"{where}: magnitude above {self.limit}")
        if self.lo is not None and min(flat) < self.lo:
            raise ProtocolError(f"{where}: value below {self.lo}")
        if self.unit:
            width = arr.shape[-1] if arr.ndim else 1
            worst = max(abs(math.hypot(*flat[k:k + width]) - 1.0)
                        for k in range(0, len(flat), width))
            if worst > UNIT_TOL:
                raise ProtocolError(f"{where}: not unit (|norm - 1| = {worst:.3g})")

    def _check_shape(self, shape: tuple[int, ...], where: str) -> None:
        want = self.shape
        if len(shape) == len(want) and shape[1:] == want[1:] and (
                shape[0] <= self.max_rows if want[0] is None else shape[0] == want[0]):
            return
        if len(shape) != len(want) or any(
                w is not None and got != w for got, w in zip(shape, want, strict=True)):
            raise ProtocolError(f"{where}: shape {shape}, expected {self._shape_text()}")
        if shape and want[0] is None and shape[0] > self.max_rows:
            raise ProtocolError(f"{where}: {shape[0]} rows, at most {self.max_rows}")

    def _shape_text(self) -> str:
        return "(" + ", ".join("n" if d is None else str(d) for d in self.shape) + ")"

    def from_wire(self, raw: Any, where: str) -> np.ndarray:
        if type(raw) is not dict or len(raw) != 2 or "shape" not in raw or "data" not in raw:
            raise ProtocolError(f"{where}: expected {{'shape', 'data'}} array map")
        shape, data = raw["shape"], raw["data"]
        if type(shape) is not list or len(shape) != len(self.shape):
            raise ProtocolError(f"{where}: bad shape {str(shape)[:40]}")
        dims = tuple(shape)
        for d in dims:
            if type(d) is not int or not 0 <= d <= _DIM.hi:
                _DIM.check(d, f"{where}.shape")
        self._check_shape(dims, where)
        size = dims[0] * dims[1] if len(dims) == 2 else math.prod(dims)
        if type(data) is not bytes or len(data) != 8 * size:
            raise ProtocolError(f"{where}: data must be {8 * size} bytes of float64")
        flat = np.frombuffer(data, dtype="<f8")
        return flat if len(dims) == 1 else flat.reshape(dims)

    def to_wire(self, value: np.ndarray) -> dict[str, Any]:
        """The wire map; a checked array is float64 already, and on a little-endian host
        its own bytes (tobytes: C order) are the wire's, without astype's copy."""
        wire = value if value.dtype == _WIRE_FLOAT else value.astype(_WIRE_FLOAT)
        data = wire.tobytes()
        return {"shape": list(value.shape), "data": data}
