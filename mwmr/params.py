"""Parameter files for the controller's model (written by ``mwmr identify``).

A parameter file is TOML with top-level keys among the identified parameters of the
parameter table (``m Jz Jw D_theta fc1..fc4``): the keys of a scenario's ``[model]``
section, checked by the same model.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from pydantic import ValidationError

from plant_fmu.reference import IDENTIFIED, RobotParams
from scenarios.loader import ModelSettings, expected_text, show_value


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
        values = ModelSettings.model_validate(data).model_dump(exclude_none=True)
    except ValidationError as exc:
        error = exc.errors()[0]
        key = ".".join(str(p) for p in error["loc"])
        if error["type"] == "extra_forbidden":
            raise ParamsError(f"{path}: unknown key {key!r}; allowed: "
                              f"{', '.join(IDENTIFIED)}") from None
        raise ParamsError(f"{path}: {key}: expected {expected_text(error)}, got "
                          f"{show_value(error['input'])}") from None
    return base.with_values(values)
