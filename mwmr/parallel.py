"""Many co-simulation runs at once: serially in this process or as tasks on Dask.

A job is a scenario, a controller name and an optional output folder. Every run is
deterministic (seeded sensors, fixed-step FMU), so serial, local-cluster and remote-cluster
execution give identical metrics.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from plant_fmu.build import cache_dir, fmu_path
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
    """Run one job (also the Dask task): ``{"metrics", "log", "error"}``.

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
        DataFrame with ``keep_log`` and no error, else None) and ``error`` (the message, or
        None).
    """
    from mwmr.master import RunError, run_scenario
    from scenarios.loader import Scenario

    scenario = Scenario.from_dict(scenario_data)
    path = fmu.local_path() if isinstance(fmu, PlantFMU) else Path(fmu)
    try:
        result = run_scenario(scenario, controller, Path(out_dir) if out_dir else None,
                              params=params, progress=False, fmu=path)
    except RunError as exc:
        return {"metrics": None, "log": None, "error": str(exc)}
    return {"metrics": result.metrics, "log": result.log if keep_log else None, "error": None}


def run_many(jobs: list[Job], workers: int | None = None, scheduler: str | None = None,
             progress: bool = True, keep_logs: bool = False, desc: str = "runs") -> list[dict]:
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

    Returns
    -------
    list of dict
        The results of :func:`run_job`.
    """
    fmu = fmu_path()  # build once, before any worker needs it
    args = [(j.scenario.to_dict(), j.controller, str(j.out_dir) if j.out_dir else None,
             j.params, keep_logs) for j in jobs]
    workers = workers or os.cpu_count() or 1
    bar = tqdm(total=len(jobs), desc=desc, unit="run", disable=not progress)
    try:
        if scheduler is None and (workers == 1 or len(jobs) == 1):
            results = []
            for a in args:
                results.append(run_job(*a[:4], str(fmu), a[4]))
                bar.update()
            return results
        from dask.distributed import Client, LocalCluster, as_completed

        cluster = None
        if scheduler is None:
            cluster = LocalCluster(n_workers=min(workers, len(jobs)), threads_per_worker=1,
                                   processes=True, dashboard_address=":0")
        client = Client(scheduler or cluster)
        try:
            plant = client.scatter(PlantFMU.read(fmu), broadcast=True, hash=False)
            futures = [client.submit(run_job, *a[:4], plant, a[4], pure=False) for a in args]
            for _ in as_completed(futures):
                bar.update()
            return client.gather(futures)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    finally:
        bar.close()
