"""One Co-Simulation instance of the plant FMU through FMPy, keeping the FMU's log messages."""

from __future__ import annotations

import multiprocessing.util
import os
import re
import shutil
from collections.abc import Sequence
from ctypes import POINTER
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2True,
    fmi2ValueReference,
)

INPUTS = ("tau1", "tau2", "tau3", "tau4", "fx", "fy", "fw")
OUTPUTS = ("x", "y", "phi", "vx", "vy", "vphi", "w1", "w2", "w3", "w4",
           "theta1", "theta2", "theta3", "theta4")
STATUS_ERROR = 3
DOSTEP_COUNTS = re.compile(
    r"(\d+) steps accepted \((\d+) Rosenbrock\), (\d+) rejected, (\d+) evaluations, "
    r"(\d+) Jacobians, (\d+) switches; next ([A-Za-z-]+)")
"""What doStep logs under the category logEvents (plant_fmu/src/fmi2_layer.c, fmi2DoStep):
accepted steps, of them Rosenbrock, rejected, evaluations, Jacobians, method switches, the
method of the next step."""


def recording_callbacks(messages: list[tuple[int, str, str]]) -> fmi2CallbackFunctions:
    """FMI callbacks whose logger appends ``(status, category, message)`` to ``messages``.

    Keep the returned object alive as long as the instance that uses it.

    Parameters
    ----------
    messages : list of tuple of (int, str, str)
        Where the logger appends the FMU's messages (FMI status, category, text).

    Returns
    -------
    fmi2CallbackFunctions
        The logger and FMPy's ``calloc``/``free`` as memory callbacks.
    """

    def logger(_env, _name, status, category, message) -> None:
        text = (message or b"").decode("utf-8", "replace").replace("%%", "%")
        # pythonfmu passes no category (NULL) for the messages of a failed instantiation
        messages.append((status, (category or b"").decode("utf-8", "replace"), text))

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    return callbacks


class PlantError(RuntimeError):
    """An FMI call returned an error; the message carries what the FMU logged."""


@dataclass
class _Loaded:
    """One FMU file as this process unpacked it (docs/design.md §3.5): its model description's
    value references, the folder it is extracted into and the FMPy slaves whose instance was
    freed, their shared library still loaded, for the next instance to take."""

    guid: str
    model_identifier: str
    refs: dict[str, int]
    unzipdir: str
    pid: int
    idle: list[FMU2Slave] = field(default_factory=list)


_LOADED: dict[tuple[str, int, int], _Loaded] = {}
"""By FMU file (path, modification time, size): what :func:`_loaded` unpacked."""


def _loaded(fmu: Path) -> _Loaded:
    """The FMU ``fmu`` unpacked by this process, once: reading the model description,
    extracting, loading the library and removing the folder again cost 6-25 ms, as much as
    the FMU's 1600 steps of a 160 s run. A process forked from one that unpacked it unpacks
    its own (the parent removes its folder when it exits)."""
    st = os.stat(fmu)
    key = (os.path.realpath(fmu), st.st_mtime_ns, st.st_size)
    entry = _LOADED.get(key)
    if entry is None or entry.pid != os.getpid():
        if not any(e.pid == os.getpid() for e in _LOADED.values()):  # this process' first
            # a multiprocessing finalizer: it runs at the interpreter's exit and also where
            # a multiprocessing child (a local Dask worker) ends, which skips atexit
            multiprocessing.util.Finalize(None, _unload, exitpriority=0)
        md = read_model_description(str(fmu))
        entry = _Loaded(md.guid, md.coSimulation.modelIdentifier,
                        {v.name: v.valueReference for v in md.modelVariables},
                        extract(str(fmu)), os.getpid())
        _LOADED[key] = entry
    return entry


def _unload() -> None:
    """Unload the idle slaves' libraries and remove the folders this process extracted."""
    for entry in _LOADED.values():
        if entry.pid == os.getpid():
            for slave in entry.idle:
                slave.freeLibrary()
            shutil.rmtree(entry.unzipdir, ignore_errors=True)
    _LOADED.clear()


class PlantInstance:
    """The plant FMU as a Co-Simulation slave: set parameters, step, read outputs.

    Parameters
    ----------
    fmu : Path
        The FMU file.
    start_values : dict of str to float
        FMU parameter name -> value, set in initialization mode (``model_variant`` set as an
        Integer).
    name : str
        FMI instance name.

    Attributes
    ----------
    refs : dict of str to int
        Value reference of every model variable by name.
    messages : list of tuple of (int, str, str)
        What the FMU logged: ``(status, category, message)``.
    slave : FMU2Slave
        The FMPy slave.

    Raises
    ------
    PlantError
        If initialization fails (the instance is then closed).
    """

    def __init__(self, fmu: Path, start_values: dict[str, float], name: str = "plant") -> None:
        self._fmu = _loaded(Path(fmu))
        self.refs = self._fmu.refs
        self.messages: list[tuple[int, str, str]] = []
        self._callbacks = recording_callbacks(self.messages)
        # the value references and value buffers of the per-step calls, made once (FMPy's
        # getReal / setReal build them on every call)
        self._in = (fmi2ValueReference * len(INPUTS))(*(self.refs[n] for n in INPUTS))
        self._out = (fmi2ValueReference * len(OUTPUTS))(*(self.refs[n] for n in OUTPUTS))
        self._in_values = np.zeros(len(INPUTS))
        self._out_values = np.zeros(len(OUTPUTS))
        self._in_ptr = self._in_values.ctypes.data_as(POINTER(fmi2Real))
        self._out_ptr = self._out_values.ctypes.data_as(POINTER(fmi2Real))
        # a slave whose instance was freed (its library loaded), else a new one
        self.slave = (self._fmu.idle.pop() if self._fmu.idle else
                      FMU2Slave(guid=self._fmu.guid, unzipDirectory=self._fmu.unzipdir,
                                modelIdentifier=self._fmu.model_identifier))
        self.slave.instanceName = name
        try:
            self.slave.instantiate(callbacks=self._callbacks)
        except Exception:
            self._fmu.idle.append(self.slave)
            raise
        self._instantiated = True
        try:
            self._call(self._initialize, start_values)
        except PlantError:
            self.close()
            raise

    def _initialize(self, start_values: dict[str, float]) -> None:
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        reals = {k: float(v) for k, v in start_values.items() if k != "model_variant"}
        self.slave.setReal([self.refs[k] for k in reals], list(reals.values()))
        if "model_variant" in start_values:
            self.slave.setInteger([self.refs["model_variant"]],
                                  [int(start_values["model_variant"])])
        self.slave.exitInitializationMode()

    def _call(self, fn, *args) -> None:
        if not self._instantiated:  # its slave may serve another instance now
            raise PlantError(f"{fn.__name__}: the plant instance is closed")
        try:
            fn(*args)
        except FMICallException as exc:
            logged = "; ".join(m for s, _c, m in self.messages if s >= STATUS_ERROR)
            raise PlantError(logged or str(exc)) from None

    def outputs(self) -> np.ndarray:
        """The outputs in OUTPUTS order.

        Returns
        -------
        numpy.ndarray
            (14,) ``x y phi vx vy vphi w1..w4 theta1..theta4`` (SI units), a new array.

        Raises
        ------
        PlantError
            If the FMI call fails.
        """
        self._call(self.slave.fmi2GetReal, self.slave.component, self._out, len(self._out),
                   self._out_ptr)
        return self._out_values.copy()

    def step(self, inputs: Sequence[float], t: float, h: float) -> None:
        """Set the inputs (INPUTS order) and advance from ``t`` by ``h``.

        Parameters
        ----------
        inputs : sequence of float
            ``tau1..tau4`` [N m] and ``fx fy fw`` [m/s, m/s, rad/s].
        t : float
            Current communication point [s].
        h : float
            Communication step size [s].

        Raises
        ------
        PlantError
            If an FMI call fails; the message carries what the FMU logged.
        """
        self._in_values[:] = inputs
        self._call(self.slave.fmi2SetReal, self.slave.component, self._in, len(self._in),
                   self._in_ptr)
        self._call(self.slave.fmi2DoStep, self.slave.component, t, h, fmi2True)

    def close(self) -> None:
        """Terminate and free the instance; its slave, with the library loaded, goes back to
        the process for the next instance (:func:`_loaded`). A second call does nothing."""
        if self._instantiated:
            try:
                self.slave.terminate()
            except FMICallException:
                pass
            self.slave.fmi2FreeInstance(self.slave.component)
            self._instantiated = False
            self._fmu.idle.append(self.slave)
