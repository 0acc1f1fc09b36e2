"""Parameter files for the controller's model (written by ``mwmr identify``)."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

from plant_fmu.reference import RobotParams

FITTED = ("m", "Jz", "Jw", "D_theta", "fc1", "fc2", "fc3", "fc4")


class ParamsError(ValueError):
    """A parameter file that cannot be used; the message names the file and the key."""


def load_params(path: Path, base: RobotParams) -> RobotParams:
    """``base`` with the values of the TOML file at ``path`` (top-level keys of FITTED).

    Keys that are absent keep the base value (e.g. a parameter identify flagged as not
    identifiable).
    """
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ParamsError(f"{path}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParamsError(f"{path}: not valid TOML: {exc}") from None
    values = {}
    for key, value in data.items():
        if key not in FITTED:
            raise ParamsError(f"{path}: unknown key {key!r}; allowed: {', '.join(FITTED)}")
        if isinstance(value, bool) or not isinstance(value, int | float) or value < 0:
            raise ParamsError(f"{path}: {key} must be a number >= 0, got {value!r}")
        values[key] = float(value)
    fc = tuple(values.pop(f"fc{i + 1}", base.fc[i]) for i in range(4))
    params = replace(base, fc=fc, **values)
    if params.m <= 0 or params.Jz <= 0:
        raise ParamsError(f"{path}: m and Jz must be > 0")
    return params
