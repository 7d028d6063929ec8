"""``scanmend batch``: repair every scan of a folder with one validated config, on Dask, resumably.

One module per concern: :mod:`.jobs` (which scans, where their outputs go, hashes), :mod:`.manifest`
(``manifest.jsonl`` and ``--resume``), :mod:`.task` (one scan's repair on a worker), :mod:`.cluster` (the Dask
cluster), :mod:`.progress` (bar, log lines, summary), :mod:`.index_page` (``index.html``), :mod:`.run`
(:func:`run_batch`, which ties them together).

Every mode goes through ``dask.distributed``: the default (and ``--scheduler local``) starts a ``LocalCluster`` of
``--workers`` single-threaded worker processes; ``--scheduler tcp://HOST:PORT`` connects to an existing cluster.
Each scan is one task. Workers read the inputs and write the outputs themselves, so with a remote cluster
INPUT_DIR and OUTDIR must be on a file system every worker sees under the same paths.

The client (this process) is the only writer of ``OUTDIR/manifest.jsonl``: a scan's line is appended after the
worker has written (atomically) all of its outputs, with flush + fsync, so a run killed at any moment leaves either
a complete scan with its line, or no line (and at worst stray hidden temporary files, removed on the next run).
``--resume`` skips the scans whose last manifest line says done, whose input size/sha256 and config hash match and
whose outputs are all there with the recorded sizes. ``OUTDIR/index.html`` is a static page of the results.
"""

from .cluster import dask_client, default_workers
from .index_page import INDEX
from .jobs import config_hash, find_scans, plan_jobs
from .manifest import MANIFEST, latest_entries, read_manifest
from .run import BatchResult, run_batch

__all__ = ["run_batch", "find_scans", "plan_jobs", "read_manifest", "latest_entries", "config_hash", "dask_client",
           "default_workers", "BatchResult", "MANIFEST", "INDEX"]
