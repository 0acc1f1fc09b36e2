"""The mwmr controller as an FMI 2.0 Co-Simulation slave (pythonfmu); docs/design.md §8.1.

This file is packed into the FMU by ``mwmr export-controller``. It needs, where the FMU runs,
a Python with the mwmr package installed (the MPC, trigger and observer are mwmr's). If that
import fails, instantiation fails with an FMI error message saying so.

pythonfmu turns a Python exception into fmi2Fatal and ``do_step`` returning False into
fmi2Discard; there is no fmi2Error from Python. A refused step (a non-finite input, a wrong
step size) therefore logs the reason with status error and returns fmi2Discard; the instance
stays usable.
"""

import sys

from pythonfmu import (
    Boolean,
    Fmi2Causality,
    Fmi2Initial,
    Fmi2Slave,
    Fmi2Variability,
    Integer,
    Real,
)
from pythonfmu.enums import Fmi2Status

try:
    from fmi_system import runtime
except Exception as exc:  # noqa: BLE001 - any failure to import is reported the same way
    runtime = None
    IMPORT_ERROR = (f"the mwmr controller FMU needs the mwmr Python package, which this Python "
                    f"({sys.executable}) cannot import: {exc!r}; install mwmr into the Python "
                    "that loads this FMU (pip install mwmr)")

class MwmrController(Fmi2Slave):
    """MPC + event trigger + disturbance observer of the scenario in the FMU's resources."""

    author = "mwmr"
    description = ("mwmr observer-based hybrid event-triggered MPC for a Mecanum-wheeled robot. "
                   "Needs Python with the mwmr package installed where it runs.")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if runtime is None:
            raise RuntimeError(IMPORT_ERROR)
        self.config = runtime.load_config(self.resources)
        self.stepper = None
        self.refused = None
        for name in runtime.CONTROLLER_INPUTS:
            setattr(self, name, 0.0)
            self._real(name, Fmi2Causality.input, Fmi2Variability.continuous)
        for name in runtime.CONTROLLER_OUTPUTS:
            setattr(self, name, 0.0)
            self._real(name, Fmi2Causality.output, Fmi2Variability.continuous,
                       initial=Fmi2Initial.exact)
        for name in runtime.FLAGS:
            setattr(self, name, 0)
            self.register_variable(Integer(
                name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                initial=Fmi2Initial.exact, description=runtime.SIGNALS[name].description))
        self.parameters = dict(self.config["parameters"])
        for name, value in self.parameters.items():
            setattr(self, name, value)
            kind = Integer if isinstance(value, int) else Real
            self.register_variable(kind(
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                description=self.config["descriptions"][name]))
        self.speed_from_angles = bool(self.config["speed_from_angles"])
        self.register_variable(Boolean(
            "speed_from_angles", causality=Fmi2Causality.parameter,
            variability=Fmi2Variability.fixed,
            description="wheel speeds from encoder increments (true) or the w inputs (false)"))

    def _real(self, name, causality, variability, description=None, initial=None):
        self.register_variable(Real(
            name, causality=causality, variability=variability, initial=initial,
            description=description or runtime.SIGNALS[name].description))

    def to_xml(self, model_options=None):
        units = {n: s.unit for n, s in runtime.SIGNALS.items()}
        units.update(self.config["units"])
        return runtime.add_units(super().to_xml(model_options or {}), units)

    def exit_initialization_mode(self):
        values = {name: getattr(self, name) for name in self.parameters}
        try:
            self.stepper = runtime.ControllerStepper(self.config, values,
                                                     bool(self.speed_from_angles))
        except runtime.StepRefused as exc:
            self.refused = str(exc)
            self.log(f"cannot start the controller: {exc}", Fmi2Status.error)

    def do_step(self, current_time, step_size):
        if self.stepper is None:
            self.log(f"refused step: {self.refused}", Fmi2Status.error)
            return False
        try:
            result = self.stepper.step(
                current_time, step_size,
                [getattr(self, n) for n in runtime.POSE_INPUTS],
                [getattr(self, n) for n in runtime.ANGLE_INPUTS],
                [getattr(self, n) for n in runtime.SPEED_INPUTS])
        except runtime.StepRefused as exc:
            self.log(f"refused step at t = {current_time:g} s: {exc}", Fmi2Status.error)
            return False
        self.tau1, self.tau2, self.tau3, self.tau4 = (float(v) for v in result.tau)
        self.fx_hat, self.fy_hat, self.fw_hat = (float(v) for v in result.f_hat)
        self.x_ref, self.y_ref, self.phi_ref = (
            float(v) for v in self.stepper.reference_pose(current_time))
        self.triggered, self.qp_failed = int(result.triggered), int(result.qp_failed)
        self.solve_ms = float(result.solve_ms or 0.0)
        return True
