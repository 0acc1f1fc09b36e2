"""Build the plant FMU (docs/design.md §3) from the C sources in ``plant_fmu/src``.

The FMU (FMI 2.0, Co-Simulation and Model Exchange, model identifier ``MWMR``) is compiled
with the system C compiler and cached under ``$MWMR_CACHE`` (default ``~/.cache/mwmr``) in a
file named by a hash of every source file, the modelDescription.xml and the build recipe.
Changing any of them gives a new name, so a stale binary is never picked up (the
compiler itself is not part of the key: a cached FMU is used without one). The cache is
written atomically (temporary file + rename), so concurrent builds are safe.

    >>> from plant_fmu.build import fmu_path
    >>> path = fmu_path()            # builds on first use, then returns the cached file
"""

from __future__ import annotations

import hashlib
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from plant_fmu.files import write_atomic

__all__ = ["BuildError", "build_fmu", "fmu_path", "cache_dir", "fmi_platform"]

MODEL_IDENTIFIER = "MWMR"
PACKAGE_DIR = Path(__file__).resolve().parent
SRC_DIR = PACKAGE_DIR / "src"
MODEL_DESCRIPTION = PACKAGE_DIR / "modelDescription.xml"
C_SOURCES = ("model.c", "fmi2_layer.c")
INCLUDE_DIRS = ("fmi2",)
CFLAGS = ("-std=c99", "-O2", "-shared", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra")
LIBS = ("-lm",)
# part of the cache key (as is this file's own text); bump to force a rebuild everywhere
BUILD_RECIPE_VERSION = "1"

BUILD_DESCRIPTION = f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier="{MODEL_IDENTIFIER}"
    description="FMI 2.0 plant FMU (Co-Simulation and Model Exchange); only libm needed">
    <SourceFileSet language="C99">
{"".join(f'      <SourceFile name="{s}"/>{chr(10)}' for s in C_SOURCES)}\
{"".join(f'      <IncludeDirectory name="{d}"/>{chr(10)}' for d in INCLUDE_DIRS)}\
    </SourceFileSet>
    <Library name="m"/>
  </BuildConfiguration>
</fmiBuildDescription>
"""


class BuildError(RuntimeError):
    """The FMU could not be built (no compiler, compiler error, inconsistent sources)."""


def fmi_platform() -> tuple[str, str]:
    """FMI 2.0 platform folder and shared library extension for this machine.

    Returns
    -------
    platform_dir : str
        ``linux64``, ``darwin64`` or ``win64`` (32-bit: ``*32``).
    ext : str
        ``.so``, ``.dylib`` or ``.dll``.
    """
    bits = "64" if sys.maxsize > 2**32 else "32"
    if sys.platform.startswith("win"):
        return f"win{bits}", ".dll"
    if sys.platform == "darwin":
        return f"darwin{bits}", ".dylib"
    return f"linux{bits}", ".so"


class CacheError(ValueError):
    """``$MWMR_CACHE`` (or the default cache) is not a usable folder (exit status 2)."""


def cache_dir() -> Path:
    """Where built FMUs are kept: ``$MWMR_CACHE`` or ``~/.cache/mwmr``.

    Returns
    -------
    Path
        The cache folder (``~`` expanded; it need not exist yet).

    Raises
    ------
    CacheError
        The path exists and is not a folder.
    """
    env = os.environ.get("MWMR_CACHE")
    path = Path(env).expanduser() if env else Path.home() / ".cache" / "mwmr"
    if path.exists() and not path.is_dir():
        name = f"MWMR_CACHE={env}" if env else str(path)
        raise CacheError(f"{name}: the FMU cache must be a folder, and this is a file")
    return path


def _source_files() -> list[Path]:
    """All C sources and headers under src/, sorted (they all go into the hash and the FMU)."""
    files = [p for p in SRC_DIR.rglob("*") if p.is_file() and p.suffix in {".c", ".h"}]
    return sorted(files, key=lambda p: p.relative_to(SRC_DIR).as_posix())


def find_compiler() -> list[str]:
    """The C compiler command: ``$CC`` (may carry flags) if found, else cc, gcc or clang."""
    env = os.environ.get("CC", "").strip()
    candidates = [shlex.split(env)] if env else []
    candidates += [["cc"], ["gcc"], ["clang"]]
    for cand in candidates:
        exe = shutil.which(cand[0])
        if exe:
            return [exe, *cand[1:]]
    raise BuildError(
        "no C compiler found (looked for $CC, cc, gcc, clang): install gcc, "
        "e.g. `apt install gcc`"
    )


def _input_hash(platform_dir: str) -> str:
    h = hashlib.sha256()
    h.update(f"recipe={BUILD_RECIPE_VERSION};platform={platform_dir};".encode())
    h.update(f"flags={' '.join(CFLAGS + LIBS)};".encode())
    h.update(BUILD_DESCRIPTION.encode())
    h.update(Path(__file__).read_bytes())  # the recipe itself: editing build.py rebuilds
    for path in [*_source_files(), MODEL_DESCRIPTION]:
        rel = path.relative_to(PACKAGE_DIR).as_posix()
        data = path.read_bytes()
        h.update(f"{rel}:{len(data)}:".encode())
        h.update(data)
    return h.hexdigest()


def _check_guid() -> None:
    """modelDescription.xml and model.h must agree on the GUID (fmi2Instantiate checks it)."""
    header = (SRC_DIR / "model.h").read_text()
    xml = MODEL_DESCRIPTION.read_text()
    m_h = re.search(r'#define\s+MODEL_GUID\s+"([^"]+)"', header)
    m_x = re.search(r'\sguid="([^"]+)"', xml)
    if not m_h or not m_x:
        raise BuildError("cannot find the GUID in src/model.h or modelDescription.xml")
    if m_h.group(1) != m_x.group(1):
        raise BuildError(
            f"GUID mismatch: src/model.h has {m_h.group(1)}, "
            f"modelDescription.xml has {m_x.group(1)}"
        )


def _compile(compiler: list[str], out_lib: Path) -> None:
    cmd = [*compiler, *CFLAGS]
    for d in INCLUDE_DIRS:
        cmd += ["-I", str(SRC_DIR / d)]
    cmd += [str(SRC_DIR / s) for s in C_SOURCES]
    cmd += ["-o", str(out_lib), *LIBS]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise BuildError(f"could not run the C compiler {compiler[0]}: {exc}") from exc
    if proc.returncode != 0 or not out_lib.is_file():
        raise BuildError(
            f"compiling the plant FMU failed (exit {proc.returncode}): {' '.join(cmd)}\n"
            f"{proc.stderr.strip()}"
        )


def _write_zip(dest: Path, lib: Path, platform_dir: str, ext: str) -> None:
    """Write the FMU archive to dest (a temporary name; the caller renames it)."""
    stamp = (2020, 1, 1, 0, 0, 0)  # fixed timestamps: same inputs, same archive layout

    def add(zf: zipfile.ZipFile, arcname: str, data: bytes) -> None:
        info = zipfile.ZipInfo(arcname, date_time=stamp)
        info.compress_type = zipfile.ZIP_DEFLATED
        info.external_attr = 0o644 << 16
        zf.writestr(info, data)

    with zipfile.ZipFile(dest, "w") as zf:
        add(zf, "modelDescription.xml", MODEL_DESCRIPTION.read_bytes())
        add(zf, f"binaries/{platform_dir}/{MODEL_IDENTIFIER}{ext}", lib.read_bytes())
        for src in _source_files():
            add(zf, "sources/" + src.relative_to(SRC_DIR).as_posix(), src.read_bytes())
        add(zf, "sources/buildDescription.xml", BUILD_DESCRIPTION.encode())


def build_fmu(out: Path | None = None, force: bool = False) -> Path:
    """Build (or reuse from the cache) the plant FMU and return its path.

    Parameters
    ----------
    out : Path, optional
        If given, the FMU is also copied there and that path is returned: into an existing
        directory as ``MWMR.fmu``, else to that file name.
    force : bool
        Rebuild even if the cache holds an FMU for the current sources.

    Returns
    -------
    Path
        The cached FMU, or its copy at ``out``.

    Raises
    ------
    BuildError
        When no C compiler is found or compilation fails (docs/design.md §3), or when
        ``src/model.h`` and ``modelDescription.xml`` disagree on the GUID.
    """
    platform_dir, ext = fmi_platform()
    _check_guid()
    digest = _input_hash(platform_dir)
    cdir = cache_dir()
    cached = cdir / f"{MODEL_IDENTIFIER}-{platform_dir}-{digest[:20]}.fmu"

    if force or not cached.is_file():
        compiler = find_compiler()  # only needed when building: a cached FMU needs none
        cdir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="mwmr-build-") as tmp:
            lib = Path(tmp) / f"{MODEL_IDENTIFIER}{ext}"
            _compile(compiler, lib)
            write_atomic(cached, lambda tmp_fmu: _write_zip(tmp_fmu, lib, platform_dir, ext))

    if out is None:
        return cached
    out = Path(out)
    target = out / f"{MODEL_IDENTIFIER}.fmu" if out.is_dir() else out
    write_atomic(target, lambda tmp: shutil.copyfile(cached, tmp))
    return target


def fmu_path() -> Path:
    """Path of the up-to-date plant FMU in the cache (built on first use).

    Returns
    -------
    Path
        The cached FMU, as returned by :func:`build_fmu` without arguments.

    Raises
    ------
    BuildError
        As :func:`build_fmu`.
    """
    return build_fmu()


if __name__ == "__main__":  # pragma: no cover - convenience: python -m plant_fmu.build
    print(build_fmu(Path(sys.argv[1]) if len(sys.argv) > 1 else None))
