"""Per-context scratch: working memory of a block's calculation that lives in the Context.

A block that needs buffers or a plant context to compute an update (a Jacobian's plant context,
the policy's hidden layer) keeps them in a cache entry with no prerequisites instead of in
``self``: each context gets its own copy when it is created (Drake clones the entry's value, a
deep copy, with the context), so two contexts advanced in turn, a clone, or two simulators in two
threads never share one. The calculation writes every part it reads before reading it, so the
copy's contents never matter; the entry is never marked out of date, and its ``Eval`` returns
the same object each time (about 1 µs).

    self._scratch = declare_scratch(self, lambda: _Buffers(n), "the update's buffers")
    ...
    buffers = self._scratch.Eval(context)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import CacheEntry, LeafSystem, ValueProducer

T = TypeVar("T")


def declare_scratch(system: LeafSystem, make: Callable[[], T], description: str) -> CacheEntry:
    """Declares on ``system`` a cache entry whose value, per context, is ``make()``.

    Args:
        system: the block, in its constructor.
        make: builds one context's scratch (called when a context is allocated; copies of a
            context hold deep copies of it).
        description: what it holds (Drake's cache-entry description).

    Returns:
        The entry; ``entry.Eval(context)`` is that context's scratch object.
    """
    return system.DeclareCacheEntry(
        description=description,
        value_producer=ValueProducer(
            allocate=lambda: AbstractValue.Make(make()), calc=lambda context, value: None
        ),
        prerequisites_of_calc={system.nothing_ticket()},
    )
