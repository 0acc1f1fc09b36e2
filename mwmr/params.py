"""Parameter files for the controller's model (written by ``mwmr identify``).

A parameter file is TOML with top-level keys among the identified parameters of the
parameter table (``m Jz Jw D_theta fc1..fc4``); each is checked against the table's bound.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from pydantic import Field, ValidationError, create_model

from controller.settings import NonNegative, Positive, Settings
from plant_fmu.reference import IDENTIFIED, PARAMETER, RobotParams
from scenarios.loader import expected_text, show_value

_BOUNDS = {"positive": Positive, "nonnegative": NonNegative}

ParameterFile = create_model(
    "ParameterFile", __base__=Settings,
    **{n: (_BOUNDS[PARAMETER[n].bound] | None, Field(None, description=PARAMETER[n].description))
       for n in IDENTIFIED},
)
"""The keys a parameter file may hold, each optional."""


class ParamsError(ValueError):
    """A parameter file that cannot be used; the message names the file and the key."""


def load_params(path: Path, base: RobotParams) -> RobotParams:
    """``base`` with the values of the TOML file at ``path``.

    Keys that are absent keep the base value (e.g. a parameter identify flagged as not
    identifiable).

    Parameters
    ----------
    path : Path
        The parameter file.
    base : RobotParams
        The robot to start from.

    Returns
    -------
    RobotParams
        ``base`` with the file's values.

    Raises
    ------
    ParamsError
        With one line naming the file and the key: the file cannot be read or is not valid
        TOML, a key is unknown, or a value is not a finite number within its bound.
    """
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ParamsError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ParamsError(f"{path}: not valid TOML: not UTF-8 ({exc.reason})") from None
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise ParamsError(f"{path}: not valid TOML: {exc}") from None
    try:
        values = ParameterFile.model_validate(data).model_dump(exclude_none=True)
    except ValidationError as exc:
        error = exc.errors()[0]
        key = ".".join(str(p) for p in error["loc"])
        if error["type"] == "extra_forbidden":
            raise ParamsError(f"{path}: unknown key {key!r}; allowed: "
                              f"{', '.join(IDENTIFIED)}") from None
        raise ParamsError(f"{path}: {key}: expected {expected_text(error)}, got "
                          f"{show_value(error['input'])}") from None
    return base.with_values(values)
