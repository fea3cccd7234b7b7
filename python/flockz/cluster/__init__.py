"""Sweeps on a Dask cluster (``--cluster tcp://host:8786``): the client side only.

:class:`ClusterRunner` is a :class:`flockz.model.batch.Runner`: pass it to ``sweep(runner=...)``
or make it the default with :func:`on_cluster`. The scheduler and workers are Dask's own
(``dask scheduler``, ``dask worker``; deploy/README.md); design in docs/architecture.md.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator

from flockz.cluster.client import ClusterError, check_address, connect
from flockz.cluster.runner import ClusterRunner
from flockz.model.batch import use_runner

__all__ = ["ClusterError", "ClusterRunner", "add_cluster_arguments", "check_address", "connect",
           "on_cluster"]


def _address(text: str) -> str:
    try:
        return check_address(text)
    except ClusterError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--cluster: ")) from None


def add_cluster_arguments(parser: argparse.ArgumentParser) -> None:
    """``--cluster ADDRESS`` and ``--cluster-timeout S``, as every sweeping command has them."""
    parser.add_argument("--cluster", metavar="ADDRESS", default=None, type=_address,
                        help="run the runs on the Dask scheduler at ADDRESS (tcp://host:8786) "
                             "instead of in this process; results are the same bits")
    parser.add_argument("--cluster-timeout", type=float, default=10.0, metavar="S",
                        help="seconds to reach the scheduler and find a worker (default %(default)s)")


@contextlib.contextmanager
def on_cluster(address: str | None, *, timeout: float = 10.0, lost_after: float = 60.0,
               announce: bool = True) -> Iterator[ClusterRunner | None]:
    """Within the block every sweep runs on the cluster at ``address`` (None: in this process)."""
    if address is None:
        yield None
        return
    if timeout <= 0:
        raise ClusterError(f"--cluster-timeout: {timeout:g} must be > 0 s")
    with ClusterRunner(address, timeout=timeout, lost_after=lost_after) as runner, use_runner(runner):
        if announce:
            print(f"running on the {runner.describe()}", file=sys.stderr)
        yield runner
