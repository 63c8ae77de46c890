"""Array files for the learning code: atomic ``.npz`` writes and strictly checked, pickle-free reads.

Every ``.npz`` the learning code writes (datasets, policies) goes through :func:`save_npz`, written
by :func:`maples_drake.base.files.atomic_write`, so a crash never leaves a partial file. Every read goes through :func:`load_npz` with ``allow_pickle=False``
(an object array is refused, never unpickled) and checks each array's presence, shape and dtype
kind against a spec, raising :class:`~maples_drake.base.errors.InputError` naming the file and array.
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write

#: A per-array spec: (shape, dtype kind). ``None`` in a shape matches any length; a shape may use
#: a name (str) that must take the same length in every array of the file (e.g. the sample count).
Shape = tuple[int | str | None, ...]


def save_npz(path: str | Path, arrays: Mapping[str, np.ndarray]) -> Path:
    """Write ``arrays`` as an uncompressed ``.npz`` at ``path`` atomically; returns ``path``.

    No array may have dtype object (the file must load with ``allow_pickle=False``)."""
    path = Path(path)
    for name, array in arrays.items():
        if np.asarray(array).dtype.hasobject:
            raise ValueError(f"save_npz: array {name!r} has dtype object")
    path.parent.mkdir(parents=True, exist_ok=True)
    contents = {k: np.asarray(v) for k, v in arrays.items()}
    atomic_write(path, lambda file: np.savez(file, **contents), binary=True)
    return path


def load_npz(
    path: str | Path,
    spec: Mapping[str, tuple[Shape, str]],
    *,
    what: str = "file",
    allow_nan: tuple[str, ...] = (),
) -> dict[str, np.ndarray]:
    """Read the arrays named in ``spec`` from ``path`` and check them.

    Args:
        path: the ``.npz`` file.
        spec: ``name -> (shape, kinds)``: the expected shape (ints, ``None`` for any, or a name
            shared across arrays) and the allowed dtype kinds (``"f"`` float, ``"iu"`` integer,
            ``"U"`` text, ``"fiu"`` any real number).
        what: what the file is, for messages ("policy", "dataset").
        allow_nan: arrays that may hold NaN (e.g. an optional value stored as NaN).

    Returns:
        The arrays (floats as float64), every one finite.

    Raises:
        InputError: naming the file (and the array) when the file is missing, not an ``.npz``,
            truncated, holds an object array, lacks an array, or an array has the wrong shape,
            dtype or a non-finite value. Unknown extra arrays are refused as well.
    """
    path = Path(path)
    try:
        archive = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{what} file not found", source=path) from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise InputError(f"not a readable {what} .npz file ({error})", source=path) from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise InputError(f"not a {what} .npz archive (a bare .npy array)", source=path)
    with archive:
        names = set(archive.files)
        missing = [name for name in spec if name not in names]
        if missing:
            raise InputError(
                f"{what} file lacks the array(s) {', '.join(missing)}",
                source=path,
                field=missing[0],
            )
        extra = sorted(names - set(spec))
        if extra:
            raise InputError(f"unexpected array(s) in {what} file", source=path, field=extra[0])
        out = {}
        for name, (shape, kinds) in spec.items():
            try:
                array = archive[name]
            except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as error:
                raise InputError(
                    f"cannot read the array (corrupt or truncated file: {error})",
                    source=path,
                    field=name,
                ) from None
            if array.dtype.kind not in kinds:
                raise InputError(
                    f"dtype {array.dtype} not allowed (kinds {kinds!r})", source=path, field=name
                )
            _check_shape(array, shape, path, name)
            if array.dtype.kind in "fc":
                values = array[~np.isnan(array)] if name in allow_nan else array
                if not np.all(np.isfinite(values)):
                    raise InputError("holds a non-finite value", source=path, field=name)
            out[name] = array.astype(float) if array.dtype.kind == "f" else array
        _check_shared_lengths(out, spec, path)
        return out


def _check_shape(array: np.ndarray, shape: Shape, path: Path, name: str) -> None:
    """Rank and fixed sizes (named sizes are compared across arrays afterwards)."""
    expected = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
    fixed = all(
        want is None or isinstance(want, str) or size == want
        for size, want in zip(array.shape, shape, strict=False)
    )
    if array.ndim != len(shape) or not fixed:
        raise InputError(f"shape {array.shape}, expected {expected}", source=path, field=name)


def _check_shared_lengths(
    arrays: dict[str, np.ndarray], spec: Mapping[str, tuple[Shape, str]], path: Path
) -> None:
    """Every named size (e.g. the sample count ``S``) takes one value: the most common one; the
    first array that disagrees is named."""
    sizes: dict[str, list[tuple[str, int]]] = {}
    for name, (shape, _) in spec.items():
        for axis, want in enumerate(shape):
            if isinstance(want, str):
                sizes.setdefault(want, []).append((name, arrays[name].shape[axis]))
    for label, found in sizes.items():
        values = [size for _, size in found]
        common = max(set(values), key=values.count)
        for name, size in found:
            if size != common:
                raise InputError(
                    f"shape {arrays[name].shape}: {label} = {size} where the other arrays have "
                    f"{label} = {common}",
                    source=path,
                    field=name,
                )
