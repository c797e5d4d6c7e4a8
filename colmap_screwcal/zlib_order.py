"""Whether zlib works in this process, given the order in which pycolmap and the system's libz were loaded.

pycolmap's extension module (4.2.1's manylinux wheel, measured) links a zlib of its own and exports its symbols
(``deflate``, ``deflateEnd``, …), and also loads the system's ``libz.so.1`` as a dependency. A library is
resolved in the scope of the object that loaded it: when pycolmap is the first to load ``libz.so.1``, libz's
internal calls bind to pycolmap's copies, and the first compression anywhere in the process (Python's ``zlib``,
Pillow's PNG writer, hence matplotlib's ``savefig``) corrupts the heap and aborts it ("corrupted size vs.
prev_size", SIGABRT). Loaded before pycolmap, by Python's ``zlib`` module, ``libz.so.1`` resolves in its own
scope and every caller works. ``colmap_screwcal/__init__.py`` therefore imports ``zlib`` first; a program that
imported pycolmap before colmap_screwcal cannot be repaired, only detected (:func:`zlib_usable`), so that the
figure is skipped with a warning rather than the process aborted.
"""

from __future__ import annotations

import ctypes
import os
import sys

__all__ = ["loaded_libraries", "zlib_usable"]


class _DlPhdrInfo(ctypes.Structure):
    _fields_ = [("dlpi_addr", ctypes.c_void_p), ("dlpi_name", ctypes.c_char_p),
                ("dlpi_phdr", ctypes.c_void_p), ("dlpi_phnum", ctypes.c_uint16)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(_DlPhdrInfo), ctypes.c_size_t, ctypes.c_void_p)


def loaded_libraries() -> list[str] | None:
    """The shared objects of this process in the dynamic linker's load order (``dl_iterate_phdr``), or None
    where the platform has no such call (not glibc / musl Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None)
        iterate = libc.dl_iterate_phdr
    except (OSError, AttributeError):
        return None
    names: list[str] = []

    def visit(info, _size, _data):
        names.append(os.fsdecode(info.contents.dlpi_name or b""))
        return 0

    iterate.argtypes = [_CALLBACK, ctypes.c_void_p]
    iterate.restype = ctypes.c_int
    iterate(_CALLBACK(visit), None)
    return names


def zlib_usable(libraries: list[str] | None = None) -> bool:
    """False where pycolmap's extension module was loaded before the system's ``libz`` (then the first
    compression aborts the process, see the module's docstring); True otherwise, and where the load order is
    unknown.

    Args:
        libraries: the load order to judge (default: this process's, :func:`loaded_libraries`).
    """
    names = loaded_libraries() if libraries is None else libraries
    if not names:
        return True
    base = [os.path.basename(n) for n in names]
    core = next((i for i, (n, b) in enumerate(zip(names, base))
                 if "pycolmap" in n and b.startswith("_core")), None)
    libz = next((i for i, b in enumerate(base) if b.startswith("libz.so")), None)
    return core is None or libz is None or libz < core
