"""Imported by the workers' forkserver (``server.workers.WorkerPool``), after everything a worker shares.

The forkserver imports ``server.workers.FORKSERVER_PRELOAD`` in order and forks each session worker
from itself, so the workers share the pages of those modules (torch, numpy, scipy, viser, the
controllers) copy-on-write instead of each importing them into memory of its own. This module comes
last: ``gc.freeze()`` moves every object imported so far out of the collector's reach, so a
collection in a worker does not write to (and so copy) the shared pages of those objects.

Its import has that one effect and no other; nothing but the forkserver imports it.
"""

from __future__ import annotations

import gc

gc.collect()
gc.freeze()
