"""The errors of :mod:`fmi_system`, importable without its numerical dependencies."""


class StepRefused(ValueError):
    """A step the controller refuses (bad input, wrong step size); the message names it."""


class SspError(ValueError):
    """An SSP archive that cannot be run; the message names the archive and the part."""


class CosimError(RuntimeError):
    """libcosim could not load or run the system; the message carries libcosim's reason."""
