"""Where a study's runs execute: local spawn processes or a Dask cluster, behind one
`concurrent.futures.Executor` interface (`executor`), with a watch for a pool left with no
worker (`wait_all`) and a progress bar.

Local workers end with their parent, even a parent killed with SIGKILL (a watchdog thread
in each worker); they ignore SIGINT and SIGHUP (a Ctrl-C or a closed terminal reaches the
parent, which stops them), and when the parent leaves `executor` on an exception
(KeyboardInterrupt, or the SystemExit the `hsvs` commands turn SIGTERM and SIGHUP into,
`hsvs_drake.commands.studies.stop_on_signals`) they are killed at once, not waited for. A Dask
scheduler that does not answer as one within `CONNECT_WAIT_S` is one line; a Dask task
whose worker dies is rerun elsewhere, and a cluster left with no worker at all for
`WORKER_WAIT_S` stops the study with one line, its finished rows kept. A local worker
that dies mid-run (SIGKILL, OOM) breaks the process pool: `WorkerDied`, naming the run it
had reported starting, the finished rows kept.
"""

import asyncio
import itertools
import operator
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, Executor, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from multiprocessing import get_context

from tqdm import tqdm

from hsvs_drake.config import ConfigError

WORKER_WAIT_S = 45.0  # s, how long a Dask cluster may have no worker (with start-up: a reply within 60 s)
CONNECT_WAIT_S = 10.0  # s, how long a Dask scheduler may take to answer its handshake
MAX_SEED = 2**32 - 1  # seeds are 32-bit (`simulation.seed`)
MAX_RUNS = 100_000  # runs in one study command: past this, enumerating them alone takes minutes
KILL_WAIT_S = 5.0  # s, how long a killed worker may take to be reaped
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # each stops a study, its rows kept


class WorkerDied(RuntimeError):
    """A worker process died abruptly (killed, or out of memory) while running `running`
    (a run's description, or several when it could not be told which): the process pool
    is broken, the study stopped. The rows finished before are in the study's table."""

    def __init__(self, what: str, running: str) -> None:
        super().__init__(f"{what}: a worker process died (killed or out of memory) while running {running}")


def checked_seeds(seeds: Iterable[int], runs_per_seed: int = 1) -> list[int]:
    """The seeds of a study, each once in the order given, checked before anything runs.

    Parameters
    ----------
    seeds : iterable of int
        The seeds (a `range` is checked by its ends without being listed).
    runs_per_seed : int, optional
        Runs made with each seed (the sweep's values, the budget's cases).

    Returns
    -------
    list of int
        The distinct seeds.

    Raises
    ------
    ConfigError
        If a seed is not an integer 0..MAX_SEED (32 bits), or the study would make more
        than MAX_RUNS runs.
    """
    if isinstance(seeds, range) and len(seeds) and max(seeds[0], seeds[-1]) > MAX_SEED:
        raise ConfigError(f"seed {max(seeds[0], seeds[-1])}: seeds must fit 32 bits (0..{MAX_SEED})")
    taken = list(itertools.islice(seeds, MAX_RUNS + 1))
    for s in taken:
        try:
            ok = not isinstance(s, bool) and 0 <= operator.index(s) <= MAX_SEED
        except TypeError:
            ok = False
        if not ok:
            raise ConfigError(f"seed {s!r:.40}: seeds must be integers that fit 32 bits (0..{MAX_SEED})")
    if len(taken) > MAX_RUNS:
        raise ConfigError(f"more than {MAX_RUNS} seeds: at most {MAX_RUNS} runs in one study; split it")
    out = list(dict.fromkeys(operator.index(s) for s in taken))
    runs = len(out) * max(runs_per_seed, 1)
    if runs > MAX_RUNS:
        raise ConfigError(
            f"{len(out)} seeds × {runs_per_seed} runs each = {runs} runs: at most {MAX_RUNS} in one study; split it"
        )
    return out


class Pool(Executor):
    """An executor that says whether it has any worker left, and what a dead one ran.

    Parameters
    ----------
    inner : concurrent.futures.Executor
        The executor that runs the tasks (its owner shuts it down).
    has_workers : callable
        Returns whether the executor has at least one worker now.
    started : multiprocessing queue, optional
        Where local workers report (pid, description) of each run they start (None: a
        Dask pool, whose dead workers' tasks are rerun elsewhere).
    """

    def __init__(self, inner: Executor, has_workers: Callable[[], bool], started=None) -> None:
        self._inner = inner
        self._has_workers = has_workers
        self._started = started
        self._labels: dict[Future, str] = {}
        self._running: dict[int, str] = {}  # worker pid -> the run it started last

    def submit(self, fn: Callable, /, *args, **kwargs) -> Future:
        """Schedule `fn(*args, **kwargs)`, described by `describe_call` (`submit_as`)."""
        return self.submit_as(describe_call(fn, args), fn, *args, **kwargs)

    def submit_as(self, label: str, fn: Callable, /, *args, **kwargs) -> Future:
        """Schedule `fn(*args, **kwargs)`, described as `label` (a row's identity, such
        as "camera.rate_hz=60 seed 3") should its worker die while running it."""
        if self._started is None:
            fut = self._inner.submit(fn, *args, **kwargs)
        else:
            fut = self._inner.submit(_reported, label, fn, *args, **kwargs)
        self._labels[fut] = label
        return fut

    def died_running(self, broken: Iterable[Future]) -> str:
        """What the dead worker was running: the run a worker that exited abruptly (not
        by the SIGTERM the broken pool sends the others) reported last, else the broken
        futures' own descriptions."""
        if self._started is not None:
            while not self._started.empty():
                pid, label = self._started.get()
                self._running[pid] = label
        processes = list((getattr(self._inner, "_processes", None) or {}).values())
        # A dead worker's pipe closes an instant before it can be reaped: wait for exit codes.
        deadline = time.monotonic() + KILL_WAIT_S
        for p in processes:
            p.join(max(deadline - time.monotonic(), 0.0))
        dead = [p.pid for p in processes if p.exitcode not in (None, 0, -signal.SIGTERM)]
        named = [self._running[pid] for pid in dead if pid in self._running]
        if not named:
            named = sorted({self._labels.get(f, "a run") for f in broken})
        return named[0] if len(named) == 1 else f"one of {', '.join(named[:4])}{' ...' * (len(named) > 4)}"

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
        down on exit, after its runs. Left on an exception (KeyboardInterrupt, the
        SystemExit of a SIGTERM or SIGHUP, any error), local workers are killed at once
        and the futures not finished are cancelled (a Dask client cancels its pending
        tasks; a task already running on a Dask worker cannot be stopped from here).
        ConfigError if the scheduler cannot be reached or does not answer as a Dask
        scheduler within `CONNECT_WAIT_S`.
    """
    if scheduler:
        with _dask_client(scheduler) as client:
            # A task whose worker dies is rerun elsewhere (retries); a cluster left with
            # no worker at all is noticed by `wait_all`.
            inner = client.get_executor(pure=False, retries=2)
            try:
                yield Pool(inner, lambda: bool(client.scheduler_info().get("workers")))
            except BaseException:
                inner.shutdown(wait=False, cancel_futures=True)
                raise
        return
    # spawn, not fork: the parent has pydrake (and maybe threads) loaded already. The
    # workers end with their parent, even one killed with SIGKILL, and report each run
    # they start (to name the one a worker that dies was running).
    context = get_context("spawn")
    started = context.SimpleQueue()
    inner = ProcessPoolExecutor(
        max_workers=workers or os.cpu_count() or 1,
        mp_context=context,
        initializer=_end_with_parent,
        initargs=(os.getpid(), started),
    )
    try:
        yield Pool(inner, lambda: True, started)
    except BaseException:
        kill_workers(inner)
        raise
    inner.shutdown(wait=True)


def kill_workers(pool: ProcessPoolExecutor) -> None:
    """Stop a process pool now: cancel what has not started, SIGKILL every worker process
    (a run is Drake C++ code that no softer signal interrupts in time) and reap them, for
    at most KILL_WAIT_S.

    Parameters
    ----------
    pool : concurrent.futures.ProcessPoolExecutor
        The pool; unusable afterwards.
    """
    with _signals_held():  # a second Ctrl-C must not cut this short
        processes = list((getattr(pool, "_processes", None) or {}).values())
        for proc in processes:
            if proc.is_alive():
                proc.kill()
        pool.shutdown(wait=False, cancel_futures=True)
        deadline = time.monotonic() + KILL_WAIT_S
        for proc in processes:
            proc.join(max(deadline - time.monotonic(), 0.0))


@contextmanager
def _signals_held() -> Iterator[None]:
    """While inside: SIGINT, SIGTERM and SIGHUP are ignored (in the main thread; elsewhere
    nothing changes), their handlers restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@contextmanager
def _dask_client(scheduler: str) -> Iterator[object]:
    """A Dask client of the scheduler with at least one worker; ConfigError if there is
    none within `WORKER_WAIT_S` or the scheduler does not answer (`_probe_scheduler`)."""
    from distributed import Client

    _probe_scheduler(scheduler)
    try:
        client = Client(scheduler, timeout=f"{CONNECT_WAIT_S}s")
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


def _probe_scheduler(scheduler: str) -> None:
    """ConfigError unless a Dask scheduler answers at `scheduler` within CONNECT_WAIT_S.

    `distributed.Client` bounds the TCP connection but not the handshake that follows: a
    server of another protocol (an HTTP server, say) that accepts and then waits would
    hold it for ever. The handshake is done here first, under a deadline."""
    from distributed.comm import connect

    _check_address(scheduler)

    async def handshake() -> None:
        # connect() retries a refused connection for CONNECT_WAIT_S; the deadline after it
        # is for the handshake of a server that accepted.
        comm = await asyncio.wait_for(connect(scheduler, timeout=CONNECT_WAIT_S), 1.5 * CONNECT_WAIT_S)
        await comm.close()

    failed: list[BaseException] = []

    def probe() -> None:  # in a thread of its own: the caller may be running an event loop
        try:
            asyncio.run(handshake())
        except BaseException as e:
            failed.append(e)

    thread = threading.Thread(target=probe, daemon=True)
    thread.start()
    thread.join(1.5 * CONNECT_WAIT_S + 5.0)
    if thread.is_alive() or (failed and isinstance(failed[0], TimeoutError)):
        raise ConfigError(
            f"--scheduler {scheduler}: connected, but no Dask scheduler answered within "
            f"{1.5 * CONNECT_WAIT_S:.0f} s (is it a Dask scheduler's address?)"
        )
    if failed and not isinstance(failed[0], OSError):
        # It answered, in another protocol: an HTTP server's reply read as a Dask frame gave
        # "MemoryError: Unable to allocate 3.07 EiB"; others ValueError, struct.error.
        raise ConfigError(
            f"--scheduler {scheduler}: something answered, but not as a Dask scheduler does"
            " (is it a Dask scheduler's address?)"
        )
    if failed:  # refused, closed, no such host
        why = str(failed[0]).splitlines()[0][:120] if str(failed[0]) else ""
        raise ConfigError(
            f"--scheduler {scheduler}: cannot connect ({type(failed[0]).__name__}{': ' * bool(why)}{why})"
        )


def _check_address(scheduler: str) -> None:
    """ConfigError unless `scheduler` is tcp://HOST:PORT with a port in 1..65535 (a bad
    address found here is not mistaken for a server's reply that is not Dask's)."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        port = parse_host_port(parse_address(scheduler)[1])[1]
    except ValueError as e:
        raise ConfigError(f"--scheduler {scheduler}: not an address ({str(e)[:120]})") from None
    if not 0 < port < 65536:
        raise ConfigError(f"--scheduler {scheduler}: port {port} is not in 1..65535")


def describe_call(fn: Callable, args: tuple) -> str:
    """A run's description from its function and arguments: the function's name and its
    scalar arguments (those of a dict argument as key=value), at most 160 characters."""
    parts: list[str] = []
    for a in args:
        if isinstance(a, dict):
            parts += [f"{k}={v}" for k, v in a.items() if isinstance(v, (str, int, float))]
        elif isinstance(a, (str, int, float)):
            parts.append(str(a))
    text = f"{getattr(fn, '__name__', 'a run')}({', '.join(parts)})"
    return text if len(text) <= 160 else text[:157] + "..."


_STARTED = None  # in a local worker: the queue it reports each run it starts to


def _reported(label: str, fn: Callable, /, *args, **kwargs):
    """In a local worker: report (pid, `label`) to the parent, then run `fn`."""
    if _STARTED is not None:
        _STARTED.put((os.getpid(), label))
    return fn(*args, **kwargs)


def _end_with_parent(parent_pid: int, started=None) -> None:
    """In a worker process: ignore SIGINT and SIGHUP (a Ctrl-C or a closed terminal reaches
    the whole process group; the parent stops its workers itself) and exit as soon as the parent is gone (a killed
    parent's pool would otherwise leave its workers running, re-parented). A run's tqdm
    bar gets a thread lock, not tqdm's default semaphore shared between processes: a
    worker killed mid-run would leave that semaphore behind, and Python's resource
    tracker would print a warning about it after the study's last line. `_reported`
    tells the parent each run's start on the `started` queue."""
    global _STARTED
    _STARTED = started
    for s in (signal.SIGINT, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)
    tqdm.set_lock(threading.RLock())

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def wait_all(pool: Pool, futures: list[Future], what: str) -> Iterator[Future]:
    """Yield each future as it finishes; ConfigError if the pool has had no worker for
    `WORKER_WAIT_S` while runs are left, `WorkerDied` once a worker has died abruptly
    (after the futures that finished well; the rows finished so far are kept).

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
        Each finished future, in the order they finish (those that finish between two
        looks, in the order given).
    """
    pending = set(futures)
    # Futures that finish between two waits come back as a set: they are yielded in the
    # order they were given, so the same runs give the same order.
    place = {id(f): i for i, f in enumerate(futures)}
    idle_since = None
    while pending:
        finished, pending = wait(pending, timeout=5.0, return_when=FIRST_COMPLETED)
        finished = sorted(finished, key=lambda f: place[id(f)])
        broken = [f for f in finished if not f.cancelled() and _worker_lost(f.exception())]
        yield from (f for f in finished if f not in broken)
        if broken:
            raise WorkerDied(what, pool.died_running(broken))
        if finished or pool.alive():
            idle_since = None
        elif idle_since is None:
            idle_since = time.monotonic()
        elif time.monotonic() - idle_since > WORKER_WAIT_S:
            raise ConfigError(
                f"{what}: no worker for {WORKER_WAIT_S:.0f} s, {len(pending)} runs left undone; "
                "the finished ones are in the table: rerun to resume"
            )


def _worker_lost(error: BaseException | None) -> bool:
    """Whether a run's error says its worker died: a local pool broken by a worker that
    exited abruptly, or a Dask task whose workers died on every retry (KilledWorker)."""
    return isinstance(error, BrokenExecutor) or type(error).__name__ == "KilledWorker"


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
