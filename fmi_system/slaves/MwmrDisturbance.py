"""The scenario's disturbance f(t) (eq. 35) as an FMI 2.0 Co-Simulation slave (pythonfmu).

Packed into the SSP archive by ``mwmr export-system`` (docs/design.md §8.2); it needs Python
with the mwmr package where it runs, like the controller FMU.
"""

import sys

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

try:
    from fmi_system import runtime
except Exception as exc:  # noqa: BLE001 - any failure to import is reported the same way
    runtime = None
    IMPORT_ERROR = (f"the mwmr disturbance FMU needs the mwmr Python package, which this "
                    f"Python ({sys.executable}) cannot import: {exc!r}")


class MwmrDisturbance(Fmi2Slave):
    """Outputs ``fx fy fw``: after the step from k T, the value at (k + 1) T."""

    author = "mwmr"
    description = ("mwmr scenario disturbance fx, fy, fw (body-frame velocity disturbance). "
                   "Needs Python with the mwmr package installed where it runs.")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if runtime is None:
            raise RuntimeError(IMPORT_ERROR)
        self.config = runtime.load_config(self.resources)
        self.source = None
        self.scale = float(self.config["scenario"]["disturbance"]["scale"])
        self.register_variable(Real("scale", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed,
                                    description=runtime.SIGNALS["scale"].description))
        for name in runtime.DISTURBANCES:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.exact,
                                        description=runtime.SIGNALS[name].description))

    def to_xml(self, model_options=None):
        units = {n: s.unit for n, s in runtime.SIGNALS.items()}
        return runtime.add_units(super().to_xml(model_options or {}), units)

    def exit_initialization_mode(self):
        try:
            self.source = runtime.DisturbanceSource(self.config, self.scale)
        except runtime.StepRefused as exc:
            self.log(f"cannot start: {exc}", Fmi2Status.error)
            return
        self.fx, self.fy, self.fw = (float(v) for v in self.source.sample(0))

    def do_step(self, current_time, step_size):
        if self.source is None:
            self.log("refused step: the disturbance did not start", Fmi2Status.error)
            return False
        try:
            value = self.source.after_step(current_time, step_size)
        except runtime.StepRefused as exc:
            self.log(f"refused step at t = {current_time:g} s: {exc}", Fmi2Status.error)
            return False
        self.fx, self.fy, self.fw = (float(v) for v in value)
        return True
