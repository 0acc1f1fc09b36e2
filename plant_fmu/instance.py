"""One Co-Simulation instance of the plant FMU through FMPy, keeping the FMU's log messages."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from ctypes import POINTER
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
        md = read_model_description(str(fmu))
        self._unzipdir = extract(str(fmu))
        self.refs = {v.name: v.valueReference for v in md.modelVariables}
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
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=self._unzipdir,
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName=name)
        self.slave.instantiate(callbacks=self._callbacks)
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
        """Terminate and free the instance and remove its extracted files."""
        if self._instantiated:
            try:
                self.slave.terminate()
            except FMICallException:
                pass
            self.slave.freeInstance()
            self._instantiated = False
        shutil.rmtree(self._unzipdir, ignore_errors=True)
