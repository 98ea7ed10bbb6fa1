"""The memo of pure proofs (certificates/memo.py): exact keys, copies, and nothing kept outside ``memoizing``."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from certificates.memo import cached, fingerprint, memoizing, stats


@pytest.mark.parametrize("a,b", [
    (0.0, -0.0),
    (1.0, 1),
    (np.array([1.0, 2.0]), np.array([1.0, 2.0], dtype=np.float32)),
    (np.array([1.0, 2.0]), np.array([[1.0, 2.0]])),
    (np.array([1.0, 2.0]), [1.0, 2.0]),
    ((1.0, 2.0), [1.0, 2.0]),
    ("1", 1),
    (Fraction(1, 3), (1, 3)),
    (None, "None"),
    (True, 1),
    ({"a": 1.0}, {"a": 1.0 + 2.0 ** -52}),
    (float("nan"), -float("nan")),
    (np.nextafter(0.3, 1.0), 0.3),
    (np.float32(0.5), 0.5),
    (np.int64(3), 3),
])
def test_different_values_have_different_fingerprints(a, b):
    assert fingerprint(a) != fingerprint(b)


def test_equal_values_have_equal_fingerprints():
    a = {"w": [(np.arange(6.0).reshape(2, 3), np.zeros(2))], "acts": ("relu", "tanh"), "x": Fraction(3, 7)}
    b = {"x": Fraction(6, 14), "acts": ("relu", "tanh"), "w": [(np.arange(6.0).reshape(2, 3).copy(), np.zeros(2))]}
    assert fingerprint(a) == fingerprint(b)
    assert fingerprint(np.asfortranarray(np.arange(6.0).reshape(2, 3))) == fingerprint(np.arange(6.0).reshape(2, 3))


def test_an_object_without_an_exact_encoding_is_refused():
    with pytest.raises(TypeError, match="no exact encoding of object"):
        fingerprint(object())


def test_outside_memoizing_nothing_is_kept():
    calls = []

    def compute():
        calls.append(1)
        return [1.0]
    assert cached("f", (1.0,), compute) == [1.0]
    assert cached("f", (1.0,), compute) == [1.0]
    assert len(calls) == 2


def test_inside_memoizing_a_hit_is_a_copy_of_the_first_result():
    calls = []

    def compute():
        calls.append(1)
        return {"value": np.array([1.0, 2.0])}
    with memoizing() as store:
        first = cached("f", (np.array([0.5]), "x"), compute)
        first["value"][0] = 99.0  # a caller may change what it gets
        again = cached("f", (np.array([0.5]), "x"), compute)
        other = cached("f", (np.array([-0.5]), "x"), compute)  # another input: computed
        named = cached("g", (np.array([0.5]), "x"), compute)  # another name: computed
    assert len(calls) == 3
    np.testing.assert_array_equal(again["value"], [1.0, 2.0])
    assert other["value"] is not again["value"] and named is not again
    assert stats(store) == {"f": {"hits": 1, "misses": 2}, "g": {"hits": 0, "misses": 1}}
    assert cached("f", (np.array([0.5]), "x"), compute) and len(calls) == 4  # the block is over


def test_a_store_kept_by_the_caller_serves_several_blocks():
    store: dict = {}
    calls = []
    for _ in range(3):
        with memoizing(store):
            cached("f", 1, lambda: calls.append(1) or 7)
    assert len(calls) == 1
