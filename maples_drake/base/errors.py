"""The one error type for bad user input (files, YAML, JSON, arguments).

Every reader of user data raises :class:`InputError` with a message that names the file and the
field, e.g. ``problem.json: field 'R': not positive definite``. The command line prints that one line
to stderr and exits with code 2.
"""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad user input; ``str(error)`` is one line naming the source and the field."""

    def __init__(self, message: str, *, source: str | Path | None = None, field: str | None = None):
        parts = []
        if source is not None:
            parts.append(f"{source}:")
        if field is not None:
            parts.append(f"field '{field}':")
        parts.append(message)
        super().__init__(" ".join(parts).replace("\n", " "))
        self.source = source
        self.field = field
