"""Build generated C with the system compiler into a cached shared library, and load it.

- The compiler is ``$CC`` or ``cc`` (gcc or clang), called directly: ``-O2 -ffp-contract=off``
  (no fused multiply-adds, so C and numba give the same bits), ``-std=c99 -fPIC -shared``.
- The cache is ``$DDROBOT_C_CACHE``, else ``$XDG_CACHE_HOME/ddrobot/c``, else
  ``~/.cache/ddrobot/c``; an entry is keyed by the SHA-256 of the source, the flags and the
  compiler's own version line.
- A build goes to a private temporary folder that is renamed into place: two processes building
  the same library at once both succeed and the cache never holds a half-written file.
- Every compile says so in one line on stderr (and how long it took).
- The library is loaded with cffi's ABI mode (``dlopen``): no Python extension is built.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ddrobot.errors import InputError

__all__ = ["CFLAGS", "NoCompiler", "cache_root", "compiler", "load_library"]

CFLAGS = ("-O2", "-ffp-contract=off", "-std=c99", "-fPIC", "-shared")
_LOADED: dict[str, tuple[Any, Any]] = {}


class NoCompiler(InputError):
    """No C compiler was found (``$CC`` or ``cc``)."""


def cache_root() -> Path:
    """The folder of cached builds (``$DDROBOT_C_CACHE`` or the user's cache directory)."""
    env = os.environ.get("DDROBOT_C_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ddrobot" / "c"


def compiler() -> str:
    """The C compiler's executable (``$CC`` or ``cc``); :class:`NoCompiler` if there is none."""
    cc = (os.environ.get("CC") or "cc").split()[0]
    if _which(cc) is None:
        raise NoCompiler(
            f"CC: the C engine needs a C compiler; {cc!r} was not found (install gcc, or set CC)"
        )
    return cc


@functools.lru_cache(maxsize=8)
def _which(cc: str) -> str | None:
    return shutil.which(cc)


@functools.lru_cache(maxsize=8)
def _version(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30, check=False)
    except OSError as exc:
        raise NoCompiler(f"CC: {cc!r} does not run ({exc})") from None
    return out.stdout.splitlines()[0] if out.stdout else cc


def load_library(identity: str, source: Callable[[], str], cdef: str, label: str) -> tuple[Any, Any]:
    """(ffi, lib) of the C code ``source()`` compiled as a shared library, cached under
    ``identity`` (a digest of everything the code depends on: the source is generated only when
    the cache has no such build).

    ``cdef`` declares the functions Python calls; ``label`` names the build in the notice.
    Raises :class:`NoCompiler` without a compiler and InputError when compiling fails.
    """
    import cffi

    cc = compiler()
    key = hashlib.sha256("\0".join([identity, " ".join(CFLAGS), _version(cc)]).encode()).hexdigest()[:24]
    if key in _LOADED:
        return _LOADED[key]
    root = cache_root()
    final = root / key
    library = final / "libddr.so"
    if not library.exists():
        try:
            root.mkdir(parents=True, exist_ok=True)
            build = Path(tempfile.mkdtemp(dir=root, prefix=f".{key}-"))
        except OSError as exc:  # an unwritable cache: build for this process in a temporary folder
            root = Path(tempfile.mkdtemp(prefix="ddrobot-c-"))
            atexit.register(shutil.rmtree, root, ignore_errors=True)  # the process's own build
            print(f"ddrobot: the C engine's cache {cache_root()} is not writable ({exc.strerror}); "
                  f"building in {root} for this process", file=sys.stderr, flush=True)  # fmt: skip
            final, library = root / key, root / key / "libddr.so"
            build = Path(tempfile.mkdtemp(dir=root, prefix=f".{key}-"))
        try:
            (build / "ddr_engine.c").write_text(source(), encoding="utf-8")
            print(f"ddrobot: compiling the C engine for {label} ({cc}, once; cached in {root})",
                  file=sys.stderr, flush=True)  # fmt: skip
            t0 = time.perf_counter()
            cmd = [cc, *CFLAGS, "-o", str(build / "libddr.so"), str(build / "ddr_engine.c"), "-lm"]
            done = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if done.returncode != 0:
                first = (done.stderr.strip().splitlines() or ["no message"])[0]
                raise InputError(f"CC: compiling the C engine for {label} failed: {first}")
            print(
                f"ddrobot: C engine compiled in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True
            )
            try:
                os.rename(build, final)
            except OSError:  # another process put the same build in place first
                pass
        finally:
            if build.exists():
                shutil.rmtree(build, ignore_errors=True)
    ffi = cffi.FFI()
    ffi.cdef(cdef)
    lib = ffi.dlopen(str(library))
    _LOADED[key] = (ffi, lib)
    return ffi, lib
