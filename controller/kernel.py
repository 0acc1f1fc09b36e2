"""Build and load the MPC's C kernel (docs/design.md §4.2a): ``controller/condense.c`` (the
condensed QP's per-solve arithmetic) and ``controller/parameters.c`` (the MPC's parameter
values from its inputs), one shared library.

Compiled like the plant FMU (:mod:`plant_fmu.build`): with the system C compiler (``$CC``,
else cc, gcc or clang), cached under ``$MWMR_CACHE`` in a file named by a hash of the source,
the compiler flags and this file, written atomically (concurrent builds are safe). A cached
library needs no compiler. Loaded with ctypes; its functions take one argument, the address
of a struct filled once: :class:`Kernel` (by :class:`controller.condensed.CondensedQP`) or
:class:`Parameters` (by :class:`controller.mpc.MPC`).
"""

from __future__ import annotations

import ctypes
import hashlib
import subprocess
from pathlib import Path

from plant_fmu.build import BuildError, cache_dir, find_compiler, fmi_platform
from plant_fmu.files import write_atomic

__all__ = ["Kernel", "Parameters", "load_kernel"]

SOURCES = tuple(Path(__file__).resolve().parent / name
                for name in ("condense.c", "parameters.c"))
CFLAGS = ("-std=c11", "-O3", "-ffp-contract=off", "-shared", "-fPIC", "-fvisibility=hidden")
"""The build's flags (no -Werror: a newer compiler's new warning must not disable the fast
path on a user's machine; the tests compile the sources with every warning an error)."""
FUNCTIONS = ("mwmr_condense", "mwmr_accept", "mwmr_whole", "mwmr_whole_back",
             "mwmr_parameters")

_INT = ctypes.c_int
_PTR = ctypes.c_void_p
_FIELDS = [(n, _INT) for n in ("nx", "nd", "nk", "ngen", "nup", "nlow")]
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


class Parameters(ctypes.Structure):
    """The C struct ``Parameters`` of ``parameters.c``, field for field (flags, the closed
    form's constants, the inputs' and outputs' addresses, theta and the parameters' offsets
    in it); see there what each is."""

    _fields_ = [(n, _INT) for n in ("horizon", "model", "shift", "has_f")]
    _fields_ += [(n, ctypes.c_double) for n in ("T", "v_xy", "gyro")]
    _fields_ += [(n, _PTR) for n in ("g0", "h0", "z0", "x0", "reference", "u_prev", "f_hat",
                                     "G", "H", "d", "theta")]
    _fields_ += [(n, _INT) for n in ("off_g", "off_h", "off_x0", "off_ref", "off_u", "off_d")]


def _library_path() -> Path:
    h = hashlib.sha256()
    h.update(f"flags={' '.join(CFLAGS)};".encode())
    h.update(Path(__file__).read_bytes())
    for source in SOURCES:
        h.update(source.read_bytes())
    _, ext = fmi_platform()
    return cache_dir() / f"mpc-kernel-{h.hexdigest()[:20]}{ext}"


def _compile(out: Path) -> None:
    compiler = find_compiler()
    cmd = [*compiler, *CFLAGS, *map(str, SOURCES), "-o", str(out), "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise BuildError(f"could not run the C compiler {compiler[0]} for the MPC kernel: "
                         f"{exc}") from exc
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or [""])[0]
        raise BuildError(f"compiling the MPC kernel failed (exit {proc.returncode}, "
                         f"{' '.join(cmd)}): {first}")


def load_kernel() -> ctypes.CDLL:
    """The compiled kernel, built on first use (then from the cache).

    Returns
    -------
    ctypes.CDLL
        With :data:`FUNCTIONS`, each taking the address of a struct and returning an int:
        ``mwmr_parameters`` a :class:`Parameters` (0, or -1 for a non-finite input), the
        others a :class:`Kernel` (see ``condense.c``).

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
