"""The ``ours`` firmware's C++ core compiled for the PC and run in the twin's loop (software in the loop).

:func:`build` compiles ``firmware/pendulum_rig/src/rig_core.cpp`` (the very source the
ESP32 runs) with ``firmware/host/rig_sil.cpp`` (a C ABI) into a shared library with the
machine's own C++ compiler (``$CXX``, else ``c++``, ``g++`` or ``clang++`` on the PATH; no
toolchain is downloaded), once: the library is cached in
``$XDG_CACHE_HOME/pendulum-twin/firmware-<key>`` (``_numba_cache.cache_folder``), the key
a hash of the sources, the compiler and its flags, so an edit or another compiler builds
afresh.  Where there is no compiler, :func:`build` raises
:class:`~pendulum_twin.errors.FirmwareBuildError` saying so; nothing else needs one (the
Python model, :class:`~pendulum_twin.device.ours.OursCore`, runs the same firmware).

:class:`SilCore` is the library behind the methods of
:class:`~pendulum_twin.device.ours.OursCore` (``begin``, ``feed``, ``poll``, ``take``,
``state``), loaded with ctypes; the accelerometer is a callback into the twin's sensor
model, called at each sample.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable

from ..errors import FirmwareBuildError

#: The firmware's sources, shipped with the package (pyproject.toml's package data).
FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
SKETCH = FIRMWARE / "pendulum_rig"
CORE_SOURCES = (SKETCH / "src" / "rig_core.cpp", SKETCH / "src" / "rig_core.h")
HOST_SOURCE = FIRMWARE / "host" / "rig_sil.cpp"
#: The compilers tried, in order, after ``$CXX``.
COMPILERS = ("c++", "g++", "clang++")
FLAGS = ("-std=c++17", "-O2", "-shared", "-fPIC")
LIBRARY = "rig_sil.dll" if sys.platform == "win32" else "rig_sil.so"

_loaded: dict[Path, ctypes.CDLL] = {}


def find_compiler() -> str:
    """The C++ compiler to use: ``$CXX`` if set, else the first of :data:`COMPILERS` on the PATH."""
    cxx = os.environ.get("CXX")
    if cxx:
        path = shutil.which(cxx)
        if path is None:
            raise FirmwareBuildError(f"CXX={cxx!r}: no such compiler on the PATH; unset CXX or point it "
                                     "at a C++ compiler (g++, clang++)")
        return path
    for name in COMPILERS:
        path = shutil.which(name)
        if path:
            return path
    raise FirmwareBuildError(
        "no C++ compiler found (looked for $CXX, then " + ", ".join(COMPILERS) + " on the PATH): the ours "
        "firmware's core cannot be compiled for the PC (ours-sil); install one (Debian/Ubuntu: apt install "
        "g++; Fedora: dnf install gcc-c++; macOS: xcode-select --install; Windows: MinGW-w64's g++) or run "
        "the firmware's Python model instead (--firmware ours)")


def _key(compiler: str) -> str:
    h = hashlib.sha1()
    for f in (*CORE_SOURCES, HOST_SOURCE):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    h.update(compiler.encode())
    h.update(" ".join(FLAGS).encode())
    h.update(sys.platform.encode())
    return h.hexdigest()[:16]


def compile_command(compiler: str, output: Path, sources, include=(), flags=FLAGS) -> list[str]:
    """The compiler's command line: ``sources`` into ``output`` with ``flags``, the core's
    folder on the include path (and ``include``)."""
    inc = [f"-I{d}" for d in (SKETCH / "src", *include)]
    return [compiler, *flags, *inc, "-o", str(output), *map(str, sources)]


def run_compiler(cmd: list[str], what: str) -> None:
    """Run a compiler's command line; a failure is one FirmwareBuildError with its messages."""
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except OSError as exc:
        raise FirmwareBuildError(f"{what}: cannot run {cmd[0]}: {exc.strerror or exc}") from None
    except subprocess.TimeoutExpired:
        raise FirmwareBuildError(f"{what}: {cmd[0]} took more than 300 s") from None
    if res.returncode != 0:
        tail = "\n".join((res.stderr or res.stdout).strip().splitlines()[-30:])
        raise FirmwareBuildError(f"{what} failed ({' '.join(cmd)}):\n{tail}")


def build(force: bool = False) -> Path:
    """The compiled core's library, built now if it is not cached (or ``force``).

    Raises FirmwareBuildError when no compiler is found or the build fails.
    """
    from .._numba_cache import cache_folder

    compiler = find_compiler()
    key = _key(compiler)
    try:
        folder = cache_folder("firmware", key)
    except (OSError, RuntimeError):  # no home, or not writable: a folder of this run's own
        folder = Path(tempfile.mkdtemp(prefix=f"pendulum-twin-firmware-{key}-"))
    lib = folder / LIBRARY
    if lib.exists() and not force:
        return lib
    # built beside its final name and moved there: a concurrent build or load never sees half a file
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=LIBRARY)
    os.close(fd)
    try:
        run_compiler(compile_command(compiler, Path(tmp), (CORE_SOURCES[0], HOST_SOURCE)),
                     "compiling the rig firmware's core for the PC")
        os.replace(tmp, lib)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return lib


def load(path: Path | None = None) -> ctypes.CDLL:
    """The library (built if need be), its functions typed."""
    path = Path(path) if path is not None else build()
    if path in _loaded:
        return _loaded[path]
    lib = ctypes.CDLL(str(path))
    vp, u32, i32, p64 = ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int32, ctypes.POINTER(ctypes.c_int64)
    for name, args, res in (("rig_sil_protocol", [], i32), ("rig_sil_new", [], vp), ("rig_sil_free", [vp], None),
                            ("rig_sil_set_accel", [vp, ACCEL_FN], None), ("rig_sil_begin", [vp, u32], None),
                            ("rig_sil_feed", [vp, ctypes.c_char_p, i32], None),
                            ("rig_sil_poll", [vp, u32, i32, p64], i32), ("rig_sil_state", [vp, u32, p64], i32),
                            ("rig_sil_take", [vp, ctypes.c_char_p, i32], i32)):
        f = getattr(lib, name)
        f.argtypes, f.restype = args, res
    _loaded[path] = lib
    return lib


ACCEL_FN = ctypes.CFUNCTYPE(None, ctypes.POINTER(ctypes.c_int32))


class SilCore:
    """The compiled core (rig::Core) behind :class:`~pendulum_twin.device.ours.OursCore`'s
    methods.  ``accel() -> (x, y, z)`` counts is called at each sample; ``library``: a
    built library's path (default :func:`build`'s)."""

    def __init__(self, accel: Callable[[], tuple[int, int, int]] | None = None, library: Path | None = None):
        self._lib = load(library)
        self.accel = accel or (lambda: (0, 0, 0))

        def _accel(xyz):
            x, y, z = self.accel()
            xyz[0], xyz[1], xyz[2] = int(x), int(y), int(z)

        self._cb = ACCEL_FN(_accel)  # kept: the library holds only the pointer
        self._h = self._lib.rig_sil_new()
        self._lib.rig_sil_set_accel(self._h, self._cb)
        self._state = (ctypes.c_int64 * 5)()
        self._waiting = 0
        self._buf = ctypes.create_string_buffer(4096)

    def __del__(self):
        h, self._h = getattr(self, "_h", None), None
        if h:
            try:
                self._lib.rig_sil_free(h)
            except Exception:  # interpreter shutdown: the library may be gone already
                pass

    def begin(self, now: int) -> None:
        self._lib.rig_sil_begin(self._h, now & 0xFFFF_FFFF)
        self._waiting = self._lib.rig_sil_state(self._h, now & 0xFFFF_FFFF, self._state)

    def feed(self, data: bytes) -> None:
        if data:
            self._lib.rig_sil_feed(self._h, bytes(data), len(data))

    def poll(self, now: int, encoder: int) -> tuple[int, int, int, int, int]:
        self._waiting = self._lib.rig_sil_poll(self._h, now & 0xFFFF_FFFF, int(encoder), self._state)
        return tuple(self._state)

    def state(self, now: int) -> tuple[int, int, int, int, int]:
        self._waiting = self._lib.rig_sil_state(self._h, now & 0xFFFF_FFFF, self._state)
        return tuple(self._state)

    def take(self) -> bytes:
        out = b""
        while self._waiting:
            n = self._lib.rig_sil_take(self._h, self._buf, len(self._buf))
            out += self._buf.raw[:n]
            self._waiting -= n
        return out
