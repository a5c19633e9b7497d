"""Sweeps: one specification, a table of results, the same in-process, on the cores of one
machine and on a Dask cluster (docs/sweeps.md).

``run(spec, client=None, out=None)`` -> a pandas DataFrame, one row per run;
:func:`~.spec.load_spec` reads a TOML specification; :func:`~.execute.map_chunks` runs
any chunked task the same way (the swing-up search's robustness replay uses it).
Dask, pandas and pyarrow are the optional extra ``sweep``; nothing here imports Dask
until a client is used.
"""

from .execute import auto_chunk_size, cluster, connect, executor, map_chunks, plan, run
from .spec import METRICS, Spec, Vary, as_spec, from_mapping, load_spec

__all__ = ["run", "load_spec", "from_mapping", "as_spec", "Spec", "Vary", "METRICS", "map_chunks",
           "cluster", "connect", "executor", "plan", "auto_chunk_size"]
