"""Running experiment chunks on a Dask distributed cluster (``umd_experiment --scheduler``).

Why Dask rather than Ray: the chunks are independent, pure-Python/numpy tasks of seconds to
minutes that return plain data; Dask's ``distributed`` runs exactly that with a scheduler and
workers started from the same virtual environment (``dask scheduler``, ``dask worker``), over
plain TCP, with no object store, no GPU or actor machinery and no extra daemon per node;
``client.map`` + ``as_completed`` is all the executor needs. Ray would serve as well for this
shape of work but brings a much larger runtime for no feature used here.

Imported only when ``--scheduler`` is given; ``distributed`` is the optional extra ``cluster``
(``pip install umd_rpm[cluster]``).
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

from msg_defs.errors import ParameterError

__all__ = ['run_on_dask', 'cluster_threads']


def _client(address: str) -> Any:
    try:
        from distributed import Client
    except ImportError as exc:   # pragma: no cover - depends on the install
        msg = (f'parameter scheduler = {address!r} needs Dask distributed: '
               f'pip install "dask[distributed]" ({exc})')
        raise ParameterError(msg) from exc
    try:
        return Client(address, timeout=30, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        msg = f'parameter scheduler = {address!r}: cannot connect ({exc})'
        raise ParameterError(msg) from exc


def cluster_threads(address: str) -> int:
    """Total worker threads of the cluster at ``address`` (at least 1)."""
    client = _client(address)
    try:
        return max(1, sum(client.nthreads().values()))
    finally:
        client.close()


def _remote(fn: Callable[[Any, Callable[[float], None]], Any], task: Any) -> Any:
    return fn(task, lambda frac: None)


def run_on_dask(address: str, fn: Callable[[Any, Callable[[float], None]], Any],
                tasks: Sequence[tuple[int, Any]], *, done: Callable[[int, Any], None],
                progress: Callable[[float], None] | None = None) -> None:
    """Run ``fn(task, report)`` for every ``(index, task)`` on the cluster at ``address``.

    ``done(index, result)`` is called in this process as each chunk finishes (in completion
    order); ``progress(fraction of chunks done)`` after each. A failed chunk raises its error
    here after the others were cancelled.
    """
    from distributed import as_completed
    client = _client(address)
    try:
        futures = {client.submit(_remote, fn, task, key=f'umd-chunk-{i}-{id(task):x}',
                                 pure=False): i for i, task in tasks}
        if progress is not None:
            progress(0.0)
        finished = 0
        for fut in as_completed(list(futures), loop=client.loop):
            i = futures[fut]
            try:
                res = fut.result()
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
            done(i, res)
            finished += 1
            if progress is not None:
                progress(finished / len(futures))
    finally:
        client.close()
