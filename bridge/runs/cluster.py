"""Work spread over a Dask cluster (dask.distributed, the optional ``cluster`` extra:
``pip install 'formation-sitl[cluster]'``): the Monte Carlo study's batches and the reference
campaign's conditions, each a task that a worker runs to the end and returns whole.

The functions sent are module-level functions of this package, which every worker must have
installed (the same version: a worker runs its own copy of the code); a scenario or controller
file is read by the worker at the path given, so it must exist there too.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

INSTALL_HINT = "pip install 'formation-sitl[cluster]'"


class ClusterError(RuntimeError):
    """The cluster cannot be used (dask.distributed missing, no scheduler at the address)."""


def _client(address: str):
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError(f"--dask needs dask.distributed: {INSTALL_HINT}") from None
    try:
        return Client(address)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"--dask {address}: cannot reach the scheduler: {exc}") from None


def run_on_dask(address: str, fn: Callable, args: Sequence[tuple]) -> Iterator[tuple[int, object]]:
    """fn(*a) for each a of ``args`` on the cluster at ``address``, yielded as (position in
    ``args``, its future) in the order they finish: ``future.result()`` is fn's result, or raises
    fn's own exception. The client is closed once the last has been yielded."""
    from distributed import as_completed

    with _client(address) as client:
        futures = [client.submit(fn, *a, pure=False) for a in args]
        where = {f.key: i for i, f in enumerate(futures)}
        for future in as_completed(futures):
            yield where[future.key], future
