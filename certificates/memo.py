"""A memo of pure proofs, for a caller that proves many designs sharing parts (the certification frontier).

The frontier (``deepmpc_verify/frontier.py``) proves one config at many
disturbance scales ``s`` and for a few perturbed knobs. Some proofs do not
depend on ``s`` at all (the network's IBP and Lipschitz bounds, the unscaled
bound of ``sup |h|``, the terminal cost's exact decrease check): inside
:func:`memoizing` they are computed once per distinct input and reused.

Soundness: an entry is keyed by the *exact* value of every input of a pure,
deterministic function (:func:`fingerprint`: the bytes of every float and
array, dtype and shape included), and a hit returns a deep copy of what the
same call returned before. So a memoized proof is bit for bit the proof
recomputed: nothing is assumed about which inputs depend on ``s``; a knob
that changes an input (``R`` changes ``Q_f``) simply misses.

Outside :func:`memoizing` (``certify``, the API) :func:`cached` calls
``compute`` and keeps nothing.
"""

from __future__ import annotations

import copy
import struct
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from fractions import Fraction
from typing import Any, TypeVar

import numpy as np

__all__ = ["cached", "fingerprint", "memoizing", "stats"]

T = TypeVar("T")

_STORE: ContextVar[dict | None] = ContextVar("certificates_memo", default=None)


@contextmanager
def memoizing(store: dict | None = None) -> Iterator[dict]:
    """Within the block, :func:`cached` keeps its results in ``store`` (a new dict if None); yields the store.

    A store kept by the caller (a frontier's worker process keeps one for its
    life) serves several blocks.
    """
    store = {} if store is None else store
    token = _STORE.set(store)
    try:
        yield store
    finally:
        _STORE.reset(token)


def cached(name: str, inputs: Any, compute: Callable[[], T]) -> T:
    """``compute()``, memoized under ``(name, fingerprint(inputs))`` inside :func:`memoizing`.

    ``inputs`` must hold everything ``compute`` reads (it must be a pure
    function of them); a hit returns a deep copy, so a caller may change
    what it gets.
    """
    store = _STORE.get()
    if store is None:
        return compute()
    key = (name, fingerprint(inputs))
    if key not in store:
        store[key] = compute()
        store.setdefault(("__misses__", name), 0)
        store[("__misses__", name)] += 1
    else:
        store.setdefault(("__hits__", name), 0)
        store[("__hits__", name)] += 1
    return copy.deepcopy(store[key])


def stats(store: Mapping) -> dict[str, dict[str, int]]:
    """``{name: {"hits", "misses"}}`` of a store (a test's view of what was reused)."""
    out: dict[str, dict[str, int]] = {}
    for key, n in store.items():
        if key[0] in ("__hits__", "__misses__"):
            out.setdefault(key[1], {"hits": 0, "misses": 0})[key[0].strip("_")] = n
    return out


def fingerprint(value: Any) -> bytes:
    """An exact, unambiguous encoding of ``value`` (equal bytes iff equal values, type included).

    Handles None, bool, int, float (its IEEE bytes: ``0.0`` and ``-0.0``
    differ), complex, str, bytes, Fraction, numpy arrays and scalars (dtype,
    shape and bytes: ``np.float32(1)`` is not ``1.0``), and tuples, lists and
    dicts of these (a dict by its sorted items). Anything else is a ``TypeError``: an object's identity is
    not its value.
    """
    out = bytearray()
    _encode(value, out)
    return bytes(out)


def _encode(v: Any, out: bytearray) -> None:
    if isinstance(v, np.generic):  # a numpy scalar: by its dtype and bytes, as a 0-d array
        v = np.asarray(v)
    if v is None:
        out += b"N"
    elif isinstance(v, bool):
        out += b"T" if v else b"F"
    elif isinstance(v, int):
        s = str(int(v)).encode()
        out += b"i" + struct.pack("<I", len(s)) + s
    elif isinstance(v, float):
        out += b"f" + struct.pack("<d", float(v))
    elif isinstance(v, complex):
        out += b"c" + struct.pack("<dd", v.real, v.imag)
    elif isinstance(v, str):
        s = v.encode("utf-8", "surrogatepass")
        out += b"s" + struct.pack("<Q", len(s)) + s
    elif isinstance(v, bytes):
        out += b"b" + struct.pack("<Q", len(v)) + v
    elif isinstance(v, Fraction):
        out += b"q"
        _encode(v.numerator, out)
        _encode(v.denominator, out)
    elif isinstance(v, np.ndarray):
        if v.dtype.hasobject:
            out += b"O" + struct.pack("<I", v.ndim) + struct.pack(f"<{v.ndim}Q", *v.shape)
            for item in v.reshape(-1):
                _encode(item, out)
            return
        a = np.ascontiguousarray(v)
        dt = a.dtype.str.encode()
        out += b"a" + struct.pack("<I", len(dt)) + dt + struct.pack("<I", a.ndim)
        out += struct.pack(f"<{a.ndim}Q", *a.shape) + a.tobytes()
    elif isinstance(v, (tuple, list)):
        out += (b"(" if isinstance(v, tuple) else b"[") + struct.pack("<Q", len(v))
        for item in v:
            _encode(item, out)
    elif isinstance(v, dict):
        items = sorted(((fingerprint(k), val) for k, val in v.items()), key=lambda kv: kv[0])
        out += b"{" + struct.pack("<Q", len(items))
        for k, val in items:
            out += struct.pack("<Q", len(k)) + k
            _encode(val, out)
    else:
        raise TypeError(f"fingerprint: no exact encoding of {type(v).__name__} (pass its values, not the object)")
