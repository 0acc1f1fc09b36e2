"""Writing files whole or not at all: the one atomic writer.

Everything that writes a result (the FMU build, figures, JSON, CSV tables, parameter files)
goes through :func:`write_atomic`: the file appears complete under its name, or the earlier
file stays as it was. It lives here, in the lowest package, so the FMU build can use it; the
other packages return data and the ``mwmr`` commands write it.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def write_atomic(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``.

    A failure while writing leaves any earlier ``path`` untouched and no partial file. The
    parent folder is created if needed; the file gets the ordinary permissions of the umask.

    Parameters
    ----------
    path : Path
        The file to write.
    write : callable
        Called with the temporary file's path; writes the whole content there.

    Raises
    ------
    BaseException
        Whatever ``write`` or the rename raises, after the temporary file is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; results are ordinary files
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: Path, data: object) -> None:
    """Write ``data`` as indented, standard JSON, atomically.

    Non-finite numbers (which JSON does not have) are written as null; a mapping then gets a
    ``"non_finite"`` list naming where they were.

    Parameters
    ----------
    path : Path
        The file to write.
    data : object
        Anything ``json.dumps`` accepts.
    """
    where: list[str] = []
    clean = _finite(data, "", where)
    if where and isinstance(clean, dict):
        clean["non_finite"] = where
    text = json.dumps(clean, indent=2, allow_nan=False) + "\n"
    write_atomic(path, lambda tmp: tmp.write_text(text))


def _finite(value: object, at: str, where: list[str]) -> object:
    """``value`` with every non-finite float replaced by None (their paths in ``where``)."""
    if isinstance(value, float) and not math.isfinite(value):
        where.append(at or "(top)")
        return None
    if isinstance(value, dict):
        return {k: _finite(v, f"{at}.{k}" if at else str(k), where) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v, f"{at}[{i}]", where) for i, v in enumerate(value)]
    return value


def write_text_atomic(path: Path, text: str) -> None:
    """Write text atomically.

    Parameters
    ----------
    path : Path
        The file to write.
    text : str
        The whole content.
    """
    write_atomic(path, lambda tmp: tmp.write_text(text))
