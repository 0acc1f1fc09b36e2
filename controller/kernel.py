"""Build and load the condensing kernel ``controller/condense.c`` (docs/design.md §4.2a).

Compiled like the plant FMU (:mod:`plant_fmu.build`): with the system C compiler (``$CC``,
else cc, gcc or clang), cached under ``$MWMR_CACHE`` in a file named by a hash of the source,
the compiler flags and this file, written atomically (concurrent builds are safe). A cached
library needs no compiler. Loaded with ctypes; its functions take one argument, the address
of the :class:`Kernel` struct that :class:`controller.condensed.CondensedQP` fills once.
"""

from __future__ import annotations

import ctypes
import hashlib
import subprocess
from pathlib import Path

from plant_fmu.build import BuildError, _find_compiler, cache_dir, fmi_platform
from plant_fmu.files import write_atomic

__all__ = ["Kernel", "load_kernel"]

SOURCE = Path(__file__).resolve().parent / "condense.c"
CFLAGS = ("-std=c99", "-O3", "-shared", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra",
          "-Werror")
FUNCTIONS = ("mwmr_condense", "mwmr_accept", "mwmr_whole", "mwmr_whole_back")

_INT = ctypes.c_int
_PTR = ctypes.c_void_p
_FIELDS = [(n, _INT) for n in ("nth", "nx", "nd", "nk", "ngen", "nup", "nlow")]
_FIELDS += [(n, _PTR) for n in (
    "b_ptr", "b_col", "b_val", "g_ptr", "g_col", "g_val", "q_ptr", "q_col", "q_val",
    "s_ptr", "s_col", "s_tix", "s_base", "s_coef", "j_lo", "j_hi",
    "p_ptr", "p_col", "p_val", "c_ptr", "c_col", "c_val")]
_FIELDS += [("ncq", _INT)] + [(n, _PTR) for n in ("cq_i", "cq_j", "cq_v")]
_FIELDS += [("reduced_tol", ctypes.c_double)]
_FIELDS += [(n, _PTR) for n in (
    "theta", "b", "g_rhs", "qw", "j2", "hq", "fq", "aq", "bu", "bl", "k", "lam",
    "hc", "fc", "ac", "buw", "blw", "kw", "reduced", "w", "out")]


class Kernel(ctypes.Structure):
    """The C struct ``Kernel`` of ``condense.c``, field for field (sizes, the constant
    sparse matrices, the tolerance, the buffers' addresses); see there what each is."""

    _fields_ = _FIELDS


def _library_path() -> Path:
    h = hashlib.sha256()
    h.update(f"flags={' '.join(CFLAGS)};".encode())
    h.update(Path(__file__).read_bytes())
    h.update(SOURCE.read_bytes())
    _, ext = fmi_platform()
    return cache_dir() / f"condense-{h.hexdigest()[:20]}{ext}"


def _compile(out: Path) -> None:
    compiler = _find_compiler()
    cmd = [*compiler, *CFLAGS, str(SOURCE), "-o", str(out), "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise BuildError(f"could not run the C compiler {compiler[0]} for the MPC kernel "
                         f"{SOURCE.name}: {exc}") from exc
    if proc.returncode != 0 or not out.is_file():
        first = (proc.stderr.strip().splitlines() or [""])[0]
        raise BuildError(f"compiling the MPC kernel {SOURCE.name} failed (exit "
                         f"{proc.returncode}): {first}")


def load_kernel() -> ctypes.CDLL:
    """The compiled kernel, built on first use (then from the cache).

    Returns
    -------
    ctypes.CDLL
        With :data:`FUNCTIONS`, each taking the address of a :class:`Kernel` and returning
        an int (0 or 1, see ``condense.c``).

    Raises
    ------
    plant_fmu.build.BuildError
        No C compiler, or the compilation failed (one line).
    """
    path = _library_path()
    if not path.is_file():
        write_atomic(path, _compile)
    library = ctypes.CDLL(str(path))
    for name in FUNCTIONS:
        function = getattr(library, name)
        function.argtypes = [_PTR]
        function.restype = _INT
    return library
