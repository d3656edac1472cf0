"""Where a study's runs execute: local spawn processes or a Dask cluster, behind one
`concurrent.futures.Executor` interface (`executor`), with a watch for a pool left with no
worker (`wait_all`) and a progress bar.

Local workers end with their parent, even a parent killed with SIGKILL (a watchdog thread
in each worker); a Dask task whose worker dies is rerun elsewhere, and a cluster left with
no worker at all for `WORKER_WAIT_S` stops the study with one line, its finished rows kept.
"""

import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from multiprocessing import get_context

from tqdm import tqdm

from hsvs_drake.config import ConfigError

WORKER_WAIT_S = 45.0  # s, how long a Dask cluster may have no worker (with start-up: a reply within 60 s)


class Pool(Executor):
    """An executor that can say whether it has any worker left.

    Parameters
    ----------
    inner : concurrent.futures.Executor
        The executor that runs the tasks (its owner shuts it down).
    has_workers : callable
        Returns whether the executor has at least one worker now.
    """

    def __init__(self, inner: Executor, has_workers: Callable[[], bool]) -> None:
        self._inner = inner
        self._has_workers = has_workers

    def submit(self, fn: Callable, /, *args, **kwargs) -> Future:
        """Schedule `fn(*args, **kwargs)` on the inner executor."""
        return self._inner.submit(fn, *args, **kwargs)

    def map(self, fn: Callable, *iterables, **kwargs) -> Iterator:
        """The inner executor's `map`: results in the order of the arguments."""
        return self._inner.map(fn, *iterables, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Shut the inner executor down."""
        self._inner.shutdown(wait=wait, cancel_futures=cancel_futures)

    def alive(self) -> bool:
        """Whether the pool has at least one worker now."""
        return self._has_workers()


@contextmanager
def executor(workers: int | None = None, scheduler: str | None = None) -> Iterator[Pool]:
    """A `concurrent.futures.Executor`: local spawn processes, or a Dask cluster's
    client executor when `scheduler` (tcp://HOST:PORT) is given.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: the CPU count); unused with a scheduler.
    scheduler : str, optional
        Address of a Dask scheduler, tcp://HOST:PORT.

    Yields
    ------
    context manager of Pool
        Use as ``with executor(...) as pool``; the pool (or the Dask client) is shut
        down on exit. ConfigError if the scheduler cannot be reached.
    """
    if scheduler:
        with _dask_client(scheduler) as client:
            # A task whose worker dies is rerun elsewhere (retries); a cluster left with
            # no worker at all is noticed by `wait_all`.
            inner = client.get_executor(pure=False, retries=2)
            yield Pool(inner, lambda: bool(client.scheduler_info().get("workers")))
        return
    # spawn, not fork: the parent has pydrake (and maybe threads) loaded already. The
    # workers end with their parent, even one killed with SIGKILL.
    with ProcessPoolExecutor(
        max_workers=workers or os.cpu_count() or 1,
        mp_context=get_context("spawn"),
        initializer=_end_with_parent,
        initargs=(os.getpid(),),
    ) as inner:
        yield Pool(inner, lambda: True)


@contextmanager
def _dask_client(scheduler: str) -> Iterator[object]:
    """A Dask client of the scheduler with at least one worker; ConfigError if there is
    none within `WORKER_WAIT_S` or the scheduler does not answer."""
    from distributed import Client

    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as e:
        raise ConfigError(f"--scheduler {scheduler}: cannot connect ({type(e).__name__})") from None
    with client:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (TimeoutError, OSError):
            raise ConfigError(
                f"--scheduler {scheduler}: no worker joined in {WORKER_WAIT_S:.0f} s; start dask workers"
            ) from None
        yield client


def _end_with_parent(parent_pid: int) -> None:
    """In a worker process: exit as soon as the parent is gone (a killed parent's pool
    would otherwise leave its workers running, re-parented)."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def wait_all(pool: Pool, futures: list[Future], what: str) -> Iterator[Future]:
    """Yield each future as it finishes; ConfigError if the pool has had no worker for
    `WORKER_WAIT_S` while runs are left (the rows finished so far are kept).

    Parameters
    ----------
    pool : Pool
        The pool running the futures (asked `alive()` while none finishes).
    futures : list of Future
        The runs.
    what : str
        The study's name, for the error message.

    Yields
    ------
    Future
        Each finished future, in the order they finish.
    """
    pending = set(futures)
    idle_since = None
    while pending:
        finished, pending = wait(pending, timeout=5.0, return_when=FIRST_COMPLETED)
        yield from finished
        if finished or pool.alive():
            idle_since = None
        elif idle_since is None:
            idle_since = time.monotonic()
        elif time.monotonic() - idle_since > WORKER_WAIT_S:
            raise ConfigError(
                f"{what}: no worker for {WORKER_WAIT_S:.0f} s, {len(pending)} runs left undone; "
                "the finished ones are in the table: rerun to resume"
            )


def progress_bar(total: int, done: int, what: str = "sweep") -> tqdm:
    """A tqdm bar on stderr (in a log, refreshed at most every 10 s).

    Parameters
    ----------
    total : int
        Number of runs in all.
    done : int
        Runs already done (the bar's starting count).
    what : str, optional
        The bar's label.

    Returns
    -------
    tqdm
        The bar, to use as a context manager and `update()` once per finished run;
        refreshed at most every 0.5 s on a terminal.
    """
    tty = sys.stderr.isatty()
    return tqdm(
        total=total, initial=done, desc=what, unit="run", file=sys.stderr, mininterval=0.5 if tty else 10.0
    )
