"""row_products: a row's result does not depend on the other rows (unlike BLAS's ``@``), and it
is ``a @ b.T`` to rounding: checked against the correctly rounded sum (``math.fsum`` of the exact
products, computed with Python's fractions)."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from maples_drake.base.rowwise import row_products

PROPERTY = settings(max_examples=100, deadline=None)


@PROPERTY
@given(
    st.integers(1, 40),  # rows in the batch
    st.integers(1, 140),  # row length n (the pairwise sum's blocks start at 8 and 128)
    st.integers(1, 9),  # output columns
    st.integers(0, 2**32 - 1),
)
def test_a_row_is_the_same_in_any_batch_and_is_the_product(size, n, m, seed) -> None:
    rng = np.random.default_rng(seed)
    rows = rng.standard_normal((size, n)) * rng.choice([1e-3, 1.0, 1e3], (size, 1))
    matrix = rng.standard_normal((m, n))
    whole = row_products(rows, matrix)
    pick = rng.integers(size)
    others = rng.standard_normal((rng.integers(0, 20), n))
    batch = np.concatenate([others, rows[pick : pick + 1], others[::-1]])
    np.testing.assert_array_equal(row_products(batch, matrix)[len(others)], whole[pick])
    np.testing.assert_array_equal(row_products(rows[pick], matrix), whole[pick])  # one row
    np.testing.assert_array_equal(row_products(rows[None], matrix)[0], whole)  # a leading axis
    for i in range(m):  # to rounding: error ≤ n ε Σ|a_j b_j|
        exact = float(
            sum(Fraction(a) * Fraction(b) for a, b in zip(rows[pick], matrix[i], strict=True))
        )
        scale = math.fsum(abs(a * b) for a, b in zip(rows[pick], matrix[i], strict=True))
        assert abs(whole[pick, i] - exact) <= n * 2.3e-16 * scale
