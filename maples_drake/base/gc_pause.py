"""The cyclic garbage collector kept out of a timed section (issue 15, the step-time tail).

CPython's cyclic collector runs whenever the count of allocated container objects minus the
freed ones passes a threshold (700 for the youngest generation); a run of the oldest generation
scans every tracked object of the process (~180,000 with Drake, numpy, scipy and the built
diagram: milliseconds). :func:`garbage_collector_paused` is the documented way to keep such a
pause out of a real-time section:

1. ``gc.collect()`` once before it, while nothing is timed;
2. ``gc.freeze()``: everything alive now (the built diagram, the modules) moves to the permanent
   generation, which no later collection scans;
3. ``gc.disable()`` for the section; on leaving it the collector is enabled again, the frozen
   objects are returned to the oldest generation (``gc.unfreeze()``) and one manual
   ``gc.collect()`` frees whatever cycles the section left (outside the section's timing).

Measured (``bench``'s step-time section, 20,000 steps of the 500 Hz scene per controller): the
package's control steps allocate and free their objects in balance, so no collection runs during
a simulation in either mode; the pause is insurance for long live runs and for plug-in controllers
that allocate. A section that creates reference cycles without end would grow in memory while
the collector is off: the manual collection at the end reports how many objects it freed.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def garbage_collector_paused() -> Iterator[dict[str, int]]:
    """Collect, freeze and disable the cyclic garbage collector for the ``with`` block (module
    docstring). Yields a dict whose ``"collected"`` entry, after the block, is the number of
    unreachable objects the final manual collection freed."""
    report = {"frozen": 0, "collected": 0}
    gc.collect()
    gc.freeze()
    report["frozen"] = gc.get_freeze_count()
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield report
    finally:
        if enabled:
            gc.enable()
        gc.unfreeze()
        report["collected"] = gc.collect()
