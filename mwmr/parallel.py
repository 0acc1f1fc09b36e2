"""Many co-simulation runs at once: serially in this process or as tasks on Dask.

A job is a scenario, a controller name and an optional output folder. Every run is
deterministic (seeded sensors, fixed-step FMU), so serial, local-cluster and remote-cluster
execution give identical metrics.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import logging
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from plant_fmu.build import BuildError, cache_dir, fmu_path
from plant_fmu.files import write_atomic
from plant_fmu.reference import RobotParams


@dataclass(frozen=True)
class Job:
    """One run: ``controller`` on ``scenario``.

    Attributes
    ----------
    scenario : Scenario
        The scenario (sent to the workers as ``to_dict()``).
    controller : str
        Controller name.
    out_dir : Path or None
        Keeps its log and metrics.
    params : RobotParams or None
        The controller's model (default: the plant's parameters).
    """

    scenario: object
    controller: str
    out_dir: Path | None = None
    params: RobotParams | None = None


@dataclass(frozen=True)
class PlantFMU:
    """The plant FMU as bytes, sent with the work: a Dask worker needs only the installed
    package, never a file of the client's (its cache may be elsewhere or on another machine).

    Attributes
    ----------
    digest : str
        SHA-256 of ``data``, checked where it is unpacked.
    data : bytes
        The ``.fmu`` file.
    """

    digest: str
    data: bytes

    @classmethod
    def read(cls, path: Path) -> PlantFMU:
        """The FMU at ``path``."""
        data = Path(path).read_bytes()
        return cls(hashlib.sha256(data).hexdigest(), data)

    def local_path(self) -> Path:
        """The FMU in this machine's cache (``received/``), written once, checked by hash."""
        if hashlib.sha256(self.data).hexdigest() != self.digest:
            raise RuntimeError("the plant FMU was damaged in transit (SHA-256 differs)")
        path = cache_dir() / "received" / f"MWMR-{self.digest[:20]}.fmu"
        if not (path.is_file() and hashlib.sha256(path.read_bytes()).hexdigest() == self.digest):
            write_atomic(path, lambda tmp: tmp.write_bytes(self.data))
        return path


def run_job(scenario_data: dict, controller: str, out_dir: str | None,
            params: RobotParams | None, fmu: str | PlantFMU, keep_log: bool) -> dict:
    """Run one job (a Dask task runs several, :func:`_run_chunk`):
    ``{"metrics", "log", "error", "fatal"}``.

    Parameters
    ----------
    scenario_data : dict
        The scenario as ``Scenario.to_dict()``.
    controller : str
        Controller name.
    out_dir : str or None
        Where the run's log and metrics go.
    params : RobotParams or None
        The controller's model (default: the plant's parameters).
    fmu : str or PlantFMU
        Path of the plant FMU, or the FMU itself (unpacked into this machine's cache).
    keep_log : bool
        Return the log DataFrame.

    Returns
    -------
    dict
        ``metrics`` (None on a :class:`~mwmr.master.RunError`), ``log`` (the log
        DataFrame with ``keep_log`` and no error, else None), ``error`` (the message, or
        None) and ``fatal``: True when what the run needs cannot be built where it runs
        (a :class:`~plant_fmu.build.BuildError`, such as no C compiler for the MPC kernel:
        no job can run there, and :func:`run_many` ends with it).
    """
    from mwmr.master import RunError, run_scenario
    from scenarios.loader import Scenario

    scenario = Scenario.from_dict(scenario_data)
    path = fmu.local_path() if isinstance(fmu, PlantFMU) else Path(fmu)
    try:
        result = run_scenario(scenario, controller, Path(out_dir) if out_dir else None,
                              params=params, progress=False, fmu=path)
    except RunError as exc:
        return {"metrics": None, "log": None, "error": str(exc), "fatal": False}
    except BuildError as exc:  # returned, not raised: Dask would log a traceback
        return {"metrics": None, "log": None, "error": str(exc), "fatal": True}
    return {"metrics": result.metrics, "log": result.log if keep_log else None, "error": None,
            "fatal": False}


MAX_CHUNK = 8
"""The most jobs one Dask task runs (:func:`chunks`)."""


def chunks(n: int, workers: int) -> list[range]:
    """Consecutive ranges of ``n`` jobs, one Dask task each (docs/design.md §5.5).

    Guided self-scheduling: each range takes a quarter of a worker's share of the jobs not
    yet assigned (``(n - start) // (4 workers)``, at least 1, at most :data:`MAX_CHUNK`), so
    the tasks shrink to single jobs at the end and the workers finish together, while Dask's
    cost per task is paid 42 times for 180 jobs on two workers instead of 180 times.

    Parameters
    ----------
    n : int
        Number of jobs.
    workers : int
        Worker threads that run them.

    Returns
    -------
    list of range
        Consecutive, covering ``range(n)``.
    """
    if workers < 1:
        raise ValueError(f"chunks: workers must be >= 1, got {workers}")
    out, start = [], 0
    while start < n:
        size = min(MAX_CHUNK, max(1, (n - start) // (4 * workers)))
        out.append(range(start, start + size))
        start += size
    return out


def _run_chunk(task: Callable[..., dict], args: list[tuple], plant: PlantFMU) -> list[dict]:
    """The Dask task: ``task`` on each job's arguments (see :func:`run_many`), in order."""
    return [task(*a[:4], plant, a[4]) for a in args]


CONNECT_TIMEOUT_S = 5
"""How long to try reaching a ``--scheduler`` before giving up [s]."""


class SchedulerError(Exception):
    """The Dask scheduler given by ``--scheduler`` cannot be reached (exit status 2)."""


def _lost(exc: BaseException) -> dict:
    """The result of a job whose worker died more often than Dask allows."""
    import dask

    allowed = dask.config.get("distributed.scheduler.allowed-failures")
    return {"metrics": None, "log": None,
            "error": f"its worker died {allowed + 1} time(s) while running it (Dask retries a "
                     f"job {allowed} times: distributed.scheduler.allowed-failures); {exc}"}


_HELD: list[logging.Handler] = []
"""The logging handlers whose locks :func:`_hold_log_handlers` holds across a fork."""


def _hold_log_handlers() -> None:
    """Before this process forks: take the lock of every logging handler, waiting for any
    other thread's log write to end. A thread caught in the middle of one (a Dask event loop
    logs from its own thread) leaves the stream's internal lock taken in the child, whose
    first log line then waits forever: a forked worker hung so under pytest's log capture.
    (In the child, logging renews the handlers' locks itself.)"""
    known = logging.Logger.manager.loggerDict.copy().values()  # another thread may add one
    loggers = [logging.getLogger(), *(lg for lg in known if isinstance(lg, logging.Logger))]
    handlers = {id(h): h for logger in loggers for h in logger.handlers}
    for handler in handlers.values():
        handler.acquire()
        _HELD.append(handler)


def _release_log_handlers() -> None:
    """After the fork, in this process: give the handlers' locks back."""
    while _HELD:
        _HELD.pop().release()


def _forget_log_handlers() -> None:
    """After the fork, in the child: logging has renewed the locks; forget the old hold."""
    _HELD.clear()


@functools.cache
def guard_forks() -> None:
    """Register (once per process) the at-fork hooks that keep log writes out of a fork."""
    os.register_at_fork(before=_hold_log_handlers, after_in_parent=_release_log_handlers,
                        after_in_child=_forget_log_handlers)


LOCAL_CLUSTER_INTERVALS = {
    "distributed.admin.tick.interval": "500ms",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
}
"""The local cluster's periodic checks, less often than Dask's defaults (20 ms, 100 ms,
500 ms): the event-loop watchdog, the memory monitors (no worker of a study nears its
memory limit between two checks) and the dashboard's system monitor. 0.55 s less CPU in a
30 x 6 study (docs/design.md §5.5)."""


@contextlib.contextmanager
def _local_cluster(workers: int) -> Iterator[object]:
    """A local Dask cluster of single-threaded worker processes (docs/design.md §5.5), open
    for the ``with`` block.

    Where the platform forks (Linux), the workers are forked from this process after the
    simulation's modules are imported here, so they start with them: a spawned worker
    imports the numerical stack first, 2-5 s, as long as a dozen runs of a study. So is a
    worker that its nanny restarts after it died (the setting holds while the cluster is
    open). The workers' statistical profiler (a stack sample every 10 ms, for the dashboard,
    which no one looks at here) is off; the periodic checks run less often
    (:data:`LOCAL_CLUSTER_INTERVALS`). No thread is inside a log write when a worker is
    forked (:func:`guard_forks`). Every worker, a restarted one too, is set up by
    :class:`mwmr.local_worker.LocalWorkerPlugin` (Ctrl-C).
    """
    import dask
    from dask.distributed import LocalCluster

    import mwmr.master  # noqa: F401  (the task's modules, inherited by forked workers)
    from mwmr.local_worker import LocalWorkerPlugin

    method = "fork" if sys.platform == "linux" else "spawn"
    if method == "fork":
        guard_forks()
    with dask.config.set({"distributed.worker.multiprocessing-method": method,
                          "distributed.worker.profile.enabled": False,
                          **LOCAL_CLUSTER_INTERVALS}), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                         dashboard_address=":0", plugins={LocalWorkerPlugin()}) as cluster:
        yield cluster


def run_many(jobs: list[Job], workers: int | None = None, scheduler: str | None = None,
             progress: bool = True, keep_logs: bool = False, desc: str = "runs",
             on_result: Callable[[int, dict], None] | None = None,
             task: Callable[..., dict] = run_job) -> list[dict]:
    """Run ``jobs``; returns their results in the order of ``jobs``.

    Parameters
    ----------
    jobs : list of Job
        The runs.
    workers : int, optional
        Processes of a local Dask cluster (default: the CPU count); 1 (or a single job)
        runs in this process without Dask.
    scheduler : str, optional
        Address of an existing Dask scheduler (then ``workers`` is ignored).
    progress : bool
        Show a progress bar.
    keep_logs : bool
        Return each run's log.
    desc : str
        Label of the progress bar.
    on_result : callable, optional
        Called as ``on_result(i, result)`` in this process as soon as job ``i``'s result
        arrives (in the order they finish; on Dask with the other jobs of its task,
        :func:`chunks`), so a caller can write it at once.
    task : callable, optional
        What each job runs, with :func:`run_job`'s arguments and result (the extension point
        for a different kind of run; default :func:`run_job`).

    Returns
    -------
    list of dict
        The results of ``task``. A job whose Dask worker died more often than
        ``distributed.scheduler.allowed-failures`` allows (default 3 retries) gets an
        ``error`` saying so instead of ending the whole study.

    Raises
    ------
    SchedulerError
        ``scheduler`` cannot be reached.
    BuildError
        A job could not build what it needs where it ran (``fatal``, see :func:`run_job`),
        raised when every job has ended; the others' results went to ``on_result``.
    """
    fmu = fmu_path()  # build once, before any worker needs it
    args = [(j.scenario.to_dict(), j.controller, str(j.out_dir) if j.out_dir else None,
             j.params, keep_logs) for j in jobs]
    workers = workers or os.cpu_count() or 1
    results: list[dict | None] = [None] * len(jobs)

    fatal: list[str] = []  # jobs that could not build what they need where they ran

    def arrived(i: int, result: dict) -> None:
        if result.get("fatal"):
            fatal.append(result["error"])
        else:
            results[i] = result
            if on_result is not None:
                on_result(i, result)
        bar.update()

    def finished() -> list[dict]:
        # after every job (cancelling running ones would have the workers log it)
        if fatal:
            raise BuildError(fatal[0])
        return results

    bar = tqdm(total=len(jobs), desc=desc, unit="run", disable=not progress)
    try:
        if scheduler is None and (workers == 1 or len(jobs) <= 1):
            for i, a in enumerate(args):
                arrived(i, task(*a[:4], str(fmu), a[4]))
            return finished()
        from dask.distributed import Client, KilledWorker, as_completed

        with contextlib.ExitStack() as stack:
            target = scheduler or stack.enter_context(_local_cluster(min(workers, len(jobs))))
            try:
                client = Client(target, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as exc:
                raise SchedulerError(f"--scheduler {scheduler}: cannot connect "
                                     f"({exc})") from None
            stack.callback(client.close)  # before the cluster's
            # The FMU's bytes go with each job (41 kB): a job depends on nothing a worker
            # holds, so a worker that dies loses no other job's inputs.
            plant = PlantFMU.read(fmu)

            def submit(part: range) -> object:
                future = client.submit(_run_chunk, task, [args[i] for i in part], plant,
                                       pure=False)
                futures[future] = part
                return future

            futures: dict[object, range] = {}
            threads = sum(client.nthreads().values()) or 1
            pending = as_completed([submit(part) for part in chunks(len(args), threads)])
            # The jobs of a task whose worker died too often run again one task each, one at
            # a time: the job that kills its worker shares it with none of them.
            again: list[int] = []
            alone = None  # the future of the one running
            for future in pending:
                part = futures.pop(future)
                if future is alone:
                    alone = None
                try:
                    for i, result in zip(part, future.result(), strict=True):
                        arrived(i, result)
                except KilledWorker as exc:
                    if len(part) > 1:
                        again.extend(part)
                    else:
                        arrived(part.start, _lost(exc))
                if alone is None and again:
                    job = again.pop(0)
                    alone = submit(range(job, job + 1))
                    pending.add(alone)
            return finished()
    finally:
        bar.close()
