"""Matrix products whose rows do not depend on the other rows of the batch.

numpy's ``a @ b`` hands the product to BLAS, and a row of the result then depends on the other
rows: OpenBLAS computes the rows that fill one of its register blocks and the rows left over with
different instruction sequences (a different order of the multiply-adds, fused or not), so
``(A @ B)[0]`` and ``(A[:2] @ B)[0]`` may differ in the last bit, by how many rows there are and
on which CPU (measured on an AMD EPYC: 1e-16 per product, 1e-14 after a lock-step rollout; on an
Intel CPU the same rollouts had agreed). :func:`row_products` computes each row on its own: the
elementwise products (IEEE operations, rounded one by one) summed along the row by numpy's
pairwise sum, whose order depends on the row's length alone. A row's result is then the same
whatever else is in the batch, with any number of threads, and on any CPU.
"""

from __future__ import annotations

import numpy as np


def row_products(rows: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``rows @ matrix.T`` computed row by row (module docstring).

    Args:
        rows: (..., n).
        matrix: (m, n).

    Returns:
        (..., m): ``Σ_j rows[..., j] matrix[i, j]`` for each i, the sum in an order fixed by n.
    """
    rows = np.asarray(rows, dtype=float)
    return np.multiply(rows[..., None, :], matrix).sum(axis=-1)
