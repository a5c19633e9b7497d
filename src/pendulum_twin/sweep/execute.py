"""Running a sweep by chunks: in this process, or on a Dask cluster (``dask.distributed``).

The runs are cut into chunks of consecutive indices (:func:`auto_chunk_size`: about two
seconds of one core each); each chunk is one compiled batch
(:func:`.evaluate.compute_chunk`).  With a client the chunks are Dask tasks (the
specification scattered to every worker once); the client gathers each chunk's rows as
it completes and writes them (:class:`.store.PartStore`), so a sweep stopped and started
again computes only the missing chunks, and a worker that dies loses nothing: the
scheduler runs its chunks again elsewhere.  Since every run's draws depend only on the
seed and its index, the table is the same whatever the scheduler, the workers and the
chunking.

The generic part, :func:`map_chunks`, runs any picklable ``task(start, stop) -> dict of
arrays`` that way; the swing-up search's robustness replay uses it too
(``pendulum-twin control swingup --robust``).
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
import uuid
from typing import Any, Callable, Iterator

import numpy as np

from ..errors import LinkError, ParameterError, require
from ..progress import progress_bar

#: Physics steps (runs x steps per run) per chunk: about 2 s of one core here (~0.15 us
#: per rig-step for the rig's preset, RK4).
TARGET_STEPS = 12_000_000
#: Bounds of the automatic chunk size [runs].
MIN_CHUNK, MAX_CHUNK = 1, 250_000
#: Chunks per worker at least (the last ones balance the load).
CHUNKS_PER_WORKER = 4


def auto_chunk_size(n_runs: int, n_steps: int, workers: int = 1) -> int:
    """Runs per chunk: ``TARGET_STEPS / n_steps``, at most ``n_runs / (4 workers)`` so that
    every worker gets several chunks, within [MIN_CHUNK, MAX_CHUNK]."""
    size = TARGET_STEPS // max(int(n_steps), 1)
    size = min(size, math.ceil(n_runs / (CHUNKS_PER_WORKER * max(int(workers), 1))))
    return int(max(MIN_CHUNK, min(MAX_CHUNK, size)))


def plan(n_runs: int, size: int) -> list[tuple[int, int, int]]:
    """``[(chunk index, first run, end run), ...]`` covering ``range(n_runs)``."""
    return [(k, a, min(a + size, n_runs)) for k, a in enumerate(range(0, n_runs, size))]


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def connect(address: str, timeout: float = 10.0):
    """A ``distributed.Client`` on the scheduler at ``address`` (``tcp://HOST:8786``);
    unreachable: a one-line :class:`~pendulum_twin.errors.LinkError` naming the address."""
    distributed = require("distributed", "sweep")
    try:
        return distributed.Client(address, timeout=f"{timeout}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise LinkError(f"scheduler: {address} is unreachable ({_short(exc)}); expected a running "
                        "`dask scheduler` at tcp://HOST:PORT", argument="scheduler") from None


@contextlib.contextmanager
def cluster(scheduler: str | None = None, workers: int = 0, dashboard: bool = False) -> Iterator[Any]:
    """The client a sweep runs on: ``scheduler`` (an existing cluster's address), else a
    local cluster of ``workers`` worker processes (one thread each), else None (in-process,
    ``workers = 0``).  Closes what it opened.

    A local cluster opens no dashboard unless ``dashboard`` (then on a free port, with
    bokeh, the ``sweep`` extra; ``client.dashboard_link`` is its address); a scheduler's
    dashboard is the scheduler's own."""
    if dashboard and not scheduler and workers == 0:
        raise ParameterError("dashboard: an in-process sweep (workers = 0) has no Dask dashboard; "
                             "expected workers >= 1 or a scheduler", argument="dashboard")
    if scheduler:
        client = connect(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ParameterError(f"workers = {workers!r}: expected a number of worker processes >= 0 (0: in-process)",
                             argument="workers")
    if workers == 0:
        yield None
        return
    distributed = require("distributed", "sweep")
    if dashboard:
        require("bokeh", "sweep")  # the dashboard's server
    # the scheduler always serves HTTP (health, metrics) and binds 8787 unless told a port;
    # on a machine where 8787 is taken it warns and moves: a free port from the start, and
    # the dashboard's pages on it only when asked
    with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                  dashboard_address="127.0.0.1:0",
                                  scheduler_kwargs={"dashboard": bool(dashboard)}) as lc, \
            distributed.Client(lc) as client:
        yield client


#: One compiled batch at a time per worker process: its threads are the worker's threads,
#: and the helper threads of integrate/parallel.py are shared by the process (a second
#: batch submitted beside the first would take over their jobs).
_BATCH_LOCK = threading.Lock()


def _task(task, start: int, stop: int):
    """What a worker runs: the task on its runs, the compiled batch on the worker's threads
    (:func:`.evaluate._batch_threads`).  Returns (columns, compute seconds)."""
    from ..integrate.parallel import use_threads
    from .evaluate import _batch_threads
    with _BATCH_LOCK, use_threads(_batch_threads()):
        t0 = time.perf_counter()
        cols = task(start, stop)
        return cols, time.perf_counter() - t0


def map_chunks(task: Callable[[int, int], dict], chunks: list[tuple[int, int, int]], client=None,
               on_result: Callable[[int, dict, float], None] | None = None, progress: bool = False,
               name: str = "sweep", key: str | None = None) -> dict[int, dict]:
    """Run ``task(start, stop)`` on every chunk ``(k, start, stop)``, in-process (client
    None: one after the other, each batch on every core) or as Dask tasks on ``client``.

    ``on_result(k, cols, seconds)`` is called in this process as each chunk completes
    (in completion order; ``seconds`` its compute time on the worker); it may raise (a
    stop: the remaining chunks are cancelled).  Returns ``{k: cols}``.
    """
    results: dict[int, dict] = {}
    bar = progress_bar(sum(b - a for _, a, b in chunks), name, progress)
    try:
        if client is None:
            for k, a, b in chunks:
                t0 = time.perf_counter()
                cols = task(a, b)
                results[k] = cols
                if on_result:
                    on_result(k, cols, time.perf_counter() - t0)
                bar.update(b - a)
            return results
        distributed = require("distributed", "sweep")
        remote = client.scatter(task, broadcast=True, hash=False)
        # unique per call: a sweep started again on the same client never meets the keys
        # of its cancelled chunks
        prefix = f"{name}-{key or 'task'}-{uuid.uuid4().hex[:12]}"
        futures = {client.submit(_task, remote, a, b, key=f"{prefix}-{a}-{b}", pure=False): (k, a, b)
                   for k, a, b in chunks}
        try:
            for fut, (cols, seconds) in distributed.as_completed(futures, with_results=True):
                k, a, b = futures[fut]
                results[k] = cols
                fut.release()
                if on_result:
                    on_result(k, cols, seconds)
                bar.update(b - a)
        except BaseException:
            client.cancel(list(futures))
            raise
        return results
    finally:
        bar.close()


def executor(client=None, chunk_size: int | None = None, progress: bool = False, name: str = "runs"):
    """``executor(task, n_runs) -> {column: (n_runs,) array}``: a chunked task (a picklable
    ``task(start, stop) -> dict of arrays``, e.g. :class:`pendulum_twin.control.search.ReplayTask`)
    run by :func:`map_chunks` on ``client`` (None: in-process) and put back in run order.
    Chunks of ``chunk_size`` runs (default :func:`auto_chunk_size` from ``task.n_steps``)."""

    def run_task(task, n_runs: int) -> dict[str, np.ndarray]:
        size = chunk_size or auto_chunk_size(n_runs, getattr(task, "n_steps", 1000), _workers(client))
        chunks = plan(int(n_runs), int(size))
        parts = map_chunks(task, chunks, client, progress=progress, name=name)
        ordered = [parts[k] for k, _, _ in chunks]
        return _concat(ordered, list(ordered[0])) if ordered else {}

    return run_task


def _workers(client) -> int:
    if client is None:
        from ..integrate.parallel import check_num_threads
        return check_num_threads(None)
    info = client.scheduler_info()
    return max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))


def _concat(parts: list[dict], columns) -> dict[str, np.ndarray]:
    return {c: np.concatenate([p[c] for p in parts]) for c in columns}


def run(spec, client=None, *, out=None, chunk_size: int | None = None, progress: bool = False,
        on_chunk: Callable[[int, int], None] | None = None, max_runs: int | None = None):
    """Run a sweep; returns its table, a ``pandas.DataFrame`` with one row per run
    (``spec.columns``: ``run``, the varied values by name, the metrics), sorted by run.

    Parameters
    ----------
    spec : a :class:`~.spec.Spec`, a TOML file name or the TOML's mapping.
    client : None (in-process, the compiled batch on every core), a ``distributed.Client``
        or a scheduler address ``"tcp://HOST:8786"``.
    out : a ``.parquet`` or ``.csv`` file: the table is written there, each chunk's rows
        as it completes (``OUT.parts/``), and a sweep started again computes only the
        chunks missing there; a file of another specification is refused.
    chunk_size : runs per chunk (default :func:`auto_chunk_size`; a resumed sweep keeps
        the chunks it started with).
    progress : a progress bar on stderr.
    on_chunk : ``on_chunk(chunk index, chunks done so far)`` after each chunk is stored.
    max_runs : the most runs allowed (default ``spec.MAX_RUNS``, 10 M): a larger sweep is a
        ParameterError stating its estimate (runs, table memory, compute) before anything runs.

    ``df.attrs``: the table's provenance and units (:meth:`.spec.Spec.metadata`, also in
    the file ``out``), and ``df.attrs["sweep"]`` (not in the file): ``runs``, ``chunks`` (total), ``computed`` (chunks computed by
    this call), ``chunk_size``, ``seconds`` (wall), ``compute_seconds`` (sum of the chunks'
    compute times where they ran), ``fingerprint``.
    """
    from .spec import MAX_RUNS, as_spec

    pd = require("pandas", "sweep")
    spec = as_spec(spec)
    spec.check_size(MAX_RUNS if max_runs is None else max_runs)
    if out is not None:
        from .store import check_table_output
        check_table_output(out, spec)
    own = None
    if isinstance(client, str):
        client = own = connect(client)
    try:
        t0 = time.perf_counter()
        n = spec.n_runs
        fp = spec.fingerprint()
        if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer))
                                       or chunk_size < 1):
            raise ParameterError(f"chunk_size = {chunk_size!r}: expected a number of runs >= 1", argument="chunk_size")
        size = int(chunk_size or auto_chunk_size(n, spec.cost_steps, _workers(client)))
        store = None
        if out is not None:
            from .store import PartStore
            store = PartStore(out, fp, n, size)
            size = store.chunk_size
            if store.complete:
                df = store.read_table()
                df.attrs["sweep"] = dict(runs=n, chunks=len(plan(n, size)), computed=0, chunk_size=size,
                                         seconds=time.perf_counter() - t0, compute_seconds=0.0, fingerprint=fp)
                return df
        chunks = plan(n, size)
        parts: dict[int, dict] = {}
        if store is not None:
            done = store.done()
            for k, a, b in chunks:
                if k in done and (cols := store.read(k, b - a, spec.columns)) is not None:
                    parts[k] = cols
        todo = [c for c in chunks if c[0] not in parts]
        compute = [0.0]

        def stored(k, cols, seconds):
            compute[0] += seconds
            if store is not None:
                store.write(k, cols)
            parts[k] = cols
            if on_chunk:
                on_chunk(k, len(parts))

        task = _SpecTask(spec)
        map_chunks(task, todo, client, stored, progress, name="sweep", key=fp[:16])
        cols = _concat([parts[k] for k, _, _ in chunks], spec.columns)
        df = pd.DataFrame(cols)
        df.attrs.update(spec.metadata())
        if store is not None:
            store.finish(df)
        df.attrs["sweep"] = dict(runs=n, chunks=len(chunks), computed=len(todo), chunk_size=size,
                                 seconds=time.perf_counter() - t0, compute_seconds=compute[0], fingerprint=fp)
        return df
    finally:
        if own is not None:
            own.close()


class _SpecTask:
    """``task(start, stop)`` of a specification (picklable: what the workers are sent)."""

    def __init__(self, spec):
        self.spec = spec

    def __call__(self, start: int, stop: int) -> dict:
        from .evaluate import compute_chunk
        return compute_chunk(self.spec, start, stop)
