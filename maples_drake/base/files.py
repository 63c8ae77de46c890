"""Atomic file writes: the one way the package writes a file.

Every output file (episode CSVs and JSON, figures, reports, datasets, policies, checkpoints,
replays, ONNX graphs) is written by :func:`atomic_write`: into a temporary file in the target's
directory, flushed and fsynced, then moved over the target with :func:`os.replace`. A failure at
any point (an exception in the writer, a full disk, Ctrl-C) leaves the previous file, or no file,
and no temporary behind. The new file gets an existing target's permissions, else the usual
``0666`` less the umask (``mkstemp``'s ``0600`` is not kept).

This module imports nothing of the package: it is the lowest layer (see docs/architecture.md's
architecture table).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO, TextIO


def atomic_write(
    path: str | Path,
    write: Callable[[TextIO], object] | Callable[[BinaryIO], object],
    *,
    binary: bool = False,
) -> Path:
    """Write a file atomically (module docstring).

    Args:
        path: the file to write; its directory must exist.
        write: ``write(file)`` fills the temporary file: a text file (UTF-8, ``\\n`` line ends),
            or with ``binary=True`` a binary one (e.g. for ``np.savez``, ``torch.save``,
            ``Figure.savefig(file, format="png")``).
        binary: open the temporary in ``"wb"`` mode.

    Returns:
        ``path``.
    """
    path = Path(path)
    if path.exists():
        mode = path.stat().st_mode & 0o777
    else:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        text = {} if binary else {"encoding": "utf-8", "newline": "\n"}
        with os.fdopen(fd, "wb" if binary else "w", **text) as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.chmod(temporary, mode)
        os.replace(temporary, path)
    except BaseException:
        try:
            os.unlink(temporary)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """``atomic_write(path, lambda file: file.write(text))``; returns ``path``."""
    return atomic_write(path, lambda file: file.write(text))


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """``atomic_write(path, lambda file: file.write(data), binary=True)``; returns ``path``."""
    return atomic_write(path, lambda file: file.write(data), binary=True)
