"""``mwmr export-controller``, ``export-system`` and ``cosim``: the loop as FMI components.

The files are written here (docs/design.md §8): the FMUs and the SSP archive whole or not at
all; ``mwmr cosim``'s log one flushed row per step into a locked run folder, ``metrics.json``
last, in the layout of ``mwmr run`` (:mod:`mwmr.master`).
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from controller.metrics import compute_metrics
from mwmr.master import LOG_COLUMNS, RowWriter, float_fields
from mwmr.runfolder import run_folder
from plant_fmu.files import write_atomic, write_json_atomic
from plant_fmu.reference import RobotParams

COSIM_OUTPUTS = ("log.csv", "metrics.json")


def write_controller_fmu(scenario, controller: str, params: RobotParams, out: Path) -> int:
    """Write the controller FMU to ``out``; returns its size in bytes."""
    from fmi_system.export import controller_fmu

    data = controller_fmu(scenario, controller, params)
    write_atomic(out, lambda tmp: tmp.write_bytes(data))
    return len(data)


def write_system(scenario, controller: str, params: RobotParams, out: Path,
                 plant_fmu: Path, duration: float | None) -> int:
    """Write the SSP archive of the loop to ``out``; returns its size in bytes."""
    from fmi_system.export import system_archive

    data = system_archive(scenario, controller, params, plant_fmu, duration)
    write_atomic(out, lambda tmp: tmp.write_bytes(data))
    return len(data)


def _log_row(row: dict) -> list:
    """A libcosim row (:func:`fmi_system.libcosim_master.run_system`) in LOG_COLUMNS order.

    The master has no sensor model: the measured pose is the plant's pose.
    """
    values = dict(zip(row, float_fields([float(v) for v in row.values()]).split(","),
                      strict=True))
    values.update(x_true=values["x"], y_true=values["y"], phi_true=values["phi"])
    triggered = int(row["triggered"])
    values["triggered"], values["qp_failed"] = str(triggered), str(int(row["qp_failed"]))
    values["time"] = f"{row['time']:.10g}"
    values["solve_ms"] = f"{row['solve_ms']:.4f}" if triggered else ""
    return [values[c] for c in LOG_COLUMNS]


def run_cosim(ssp: Path, out: Path, duration: float | None = None, real_time: bool = False,
              progress: bool = True) -> dict:
    """Run the SSP archive in libcosim; ``log.csv`` and ``metrics.json`` into ``out``.

    Parameters
    ----------
    ssp : Path
        An archive written by ``mwmr export-system``.
    out : Path
        The run folder (locked and cleared as for ``mwmr run``).
    duration : float, optional
        Simulated time [s]; default the archive's stop time.
    real_time : bool
        Pace to the wall clock (libcosim's real-time mode).
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        The metrics written: those of ``mwmr run`` plus ``master``, ``real_time`` and the
        achieved ``real_time_factor``.

    Raises
    ------
    fmi_system.ssp.SspError
        The archive cannot be used (exit 2).
    fmi_system.libcosim_master.CosimError
        libcosim cannot load it, or it stopped early (exit 1; the log so far is on disk).
    """
    from fmi_system.errors import CosimError
    from fmi_system.libcosim_master import run_system
    from fmi_system.ssp import read_system

    system = read_system(Path(ssp))
    if duration is None:
        duration = system.stop_time if system.stop_time else system.scenario.simulation.duration
    steps = int(round(duration / system.step))
    with run_folder(Path(out), COSIM_OUTPUTS) as folder:
        log_file = folder / "log.csv"
        wall0 = time.perf_counter()
        with open(log_file, "wb", buffering=0) as fh, \
                tqdm(total=steps, desc="libcosim", unit="step", delay=2.0,
                     disable=not progress, leave=False) as bar:
            rows = RowWriter(fh)
            rows.write(LOG_COLUMNS)
            try:
                result = run_system(system, duration, real_time,
                                    on_row=lambda row: rows.write(_log_row(row)),
                                    on_step=lambda n: bar.update(n - bar.n))
            except KeyboardInterrupt:
                _finish(folder, log_file, system, duration, real_time, wall0, "interrupted",
                        None)
                raise
        metrics = _finish(folder, log_file, system, duration, real_time, wall0,
                          result.failure, result)
    if result.failure is not None:
        raise CosimError(f"{result.failure}; log up to that step in {log_file}")
    return metrics


def _finish(folder: Path, log_file: Path, system, duration: float, real_time: bool,
            wall0: float, failure: str | None, result) -> dict:
    log = pd.read_csv(log_file)
    metrics = compute_metrics(log, system.step)
    metrics.update(
        controller=system.controller,
        scenario=str(system.path),
        master="libcosim",
        complete=failure is None,
        reason=failure,
        qp_failures=int(log["qp_failed"].sum()),
        duration_s=duration,
        real_time=real_time,
        real_time_factor=None if result is None else result.real_time_factor,
        libcosim_rolling_rtf=None if result is None else result.libcosim_rolling_rtf,
        wall_s=time.perf_counter() - wall0,
    )
    write_json_atomic(folder / "metrics.json", metrics)
    return metrics
