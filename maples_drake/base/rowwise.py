"""Matrix products whose rows do not depend on the other rows of the batch.

numpy's ``a @ b`` hands the product to BLAS, and a row of the result then depends on the other
rows: OpenBLAS computes the rows that fill one of its register blocks and the rows left over with
different instruction sequences (a different order of the multiply-adds, fused or not), so
``(A @ B)[0]`` and ``(A[:2] @ B)[0]`` may differ in the last bit, by how many rows there are and
on which CPU (measured on an AMD EPYC: 1e-16 per product, 1e-14 after a lock-step rollout; on an
Intel CPU the same rollouts had agreed). :func:`row_products` computes each row on its own: the
elementwise products (IEEE operations, rounded one by one) summed along the row in an order that
depends on the row's length alone. A row's result is then the same
whatever else is in the batch, with any number of threads, and on any CPU.
"""

from __future__ import annotations

import numpy as np

#: Rows up to this long are summed left to right in one pass per column of ``matrix`` (fast for
#: the policy's 9 or 12 inputs); longer ones by numpy's pairwise sum. Either order is fixed by n.
SEQUENTIAL_MAX = 16


def row_products(rows: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``rows @ matrix.T`` computed row by row (module docstring).

    Args:
        rows: (..., n).
        matrix: (m, n).

    Returns:
        (..., m): ``Σ_j rows[..., j] matrix[i, j]`` for each i, summed in an order fixed by n
        (left to right for n ≤ :data:`SEQUENTIAL_MAX`, else numpy's pairwise sum).
    """
    rows = np.asarray(rows, dtype=float)
    n = matrix.shape[1]
    if n > SEQUENTIAL_MAX:
        return np.multiply(rows[..., None, :], matrix).sum(axis=-1)
    out = rows[..., 0:1] * matrix[:, 0]
    for j in range(1, n):
        out += rows[..., j : j + 1] * matrix[:, j]
    return out
