"""The one gateway to OpenGL: picks the offscreen backend and imports pyrender.

``PYOPENGL_PLATFORM`` must be set **before the first ``import OpenGL``** anywhere in the
process: PyOpenGL binds its function pointers to one platform (EGL, OSMesa, GLX) at import
time and cannot switch afterwards. So :func:`select_backend` decides without importing
OpenGL: it probes EGL through ``ctypes`` (load ``libEGL``, get a display, initialise it) and
falls back to OSMesa when ``libOSMesa`` can be loaded. Headless machines have no X server, so
GLX (PyOpenGL's default) is never the right choice here.

A user's choice wins: ``PYOPENGL_PLATFORM=egl`` or ``=osmesa`` set in the environment is
kept as it is. Worker processes are started with ``spawn`` (forking a process that holds a GL
context hangs) and inherit the chosen value through the environment, so the probe runs once.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

from augkit.errors import MissingDependencyError

_BACKENDS = ("egl", "osmesa")
_INSTALL_HINT = (
    "no offscreen OpenGL backend works: install Mesa's EGL (apt-get install libegl1 libgl1-mesa-dri) "
    "or OSMesa (apt-get install libosmesa6; `make sysdeps` does this), or set PYOPENGL_PLATFORM=egl|osmesa"
)


def _egl_works() -> bool:
    """True if libEGL loads and a display initialises (what pyrender's EGL platform does)."""
    name = ctypes.util.find_library("EGL") or "libEGL.so.1"
    try:
        egl = ctypes.CDLL(name)
    except OSError:
        return False
    try:
        egl.eglGetProcAddress.restype = ctypes.c_void_p
        egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
        egl.eglGetDisplay.restype = ctypes.c_void_p
        egl.eglGetDisplay.argtypes = [ctypes.c_void_p]
        egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int)]
        egl.eglTerminate.argtypes = [ctypes.c_void_p]
        display = None
        query = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
        get_platform_display = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
        if query and get_platform_display:
            # pyrender asks for device 0 (EGL_DEVICE_ID) through EGL_EXT_platform_device.
            q = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_int))(query)
            n = ctypes.c_int(0)
            if not q(0, None, ctypes.byref(n)) or n.value < 1:
                return False
            devices = (ctypes.c_void_p * n.value)()
            q(n.value, devices, ctypes.byref(n))
            idx = int(os.environ.get("EGL_DEVICE_ID", "0"))
            if idx >= n.value:
                return False
            gpd = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p)(
                get_platform_display
            )
            display = gpd(0x313F, devices[idx], None)  # EGL_PLATFORM_DEVICE_EXT
        else:
            display = egl.eglGetDisplay(None)
        if not display:
            return False
        major, minor = ctypes.c_int(), ctypes.c_int()
        if not egl.eglInitialize(display, ctypes.byref(major), ctypes.byref(minor)):
            return False
        egl.eglTerminate(display)
        return True
    except (AttributeError, OSError, ValueError):
        return False


def _osmesa_works() -> bool:
    name = ctypes.util.find_library("OSMesa") or "libOSMesa.so.8"
    try:
        ctypes.CDLL(name)
    except OSError:
        return False
    return True


def select_backend() -> str:
    """Set ``PYOPENGL_PLATFORM`` (if unset) to a working offscreen backend and return it.

    Returns
    -------
    ``"egl"`` or ``"osmesa"``.

    Raises
    ------
    MissingDependencyError : neither backend loads (with the packages to install), or
        OpenGL was imported earlier for another platform.
    """
    chosen = os.environ.get("PYOPENGL_PLATFORM")
    if chosen:
        if chosen not in _BACKENDS:
            raise MissingDependencyError(
                f"PYOPENGL_PLATFORM={chosen!r} is not an offscreen backend; use egl or osmesa (or unset it)"
            )
        return chosen
    if "OpenGL" in sys.modules:
        raise MissingDependencyError(
            "OpenGL was imported before augkit.render chose a platform; import augkit.render first "
            "or set PYOPENGL_PLATFORM=egl|osmesa"
        )
    for name, works in (("egl", _egl_works), ("osmesa", _osmesa_works)):
        if works():
            os.environ["PYOPENGL_PLATFORM"] = name
            return name
    raise MissingDependencyError(_INSTALL_HINT)


def import_pyrender():
    """``import pyrender`` on the selected backend; returns (module, backend).

    The ``render`` extra installs pyrender2 (the numpy-2 fork of pyrender 0.1.45, imported as
    ``pyrender``). pyrender 0.1.45 itself still works (bench/bench_render.py measures it
    beside pyrender2): it uses ``np.infty``, which numpy 2 removed, so the alias is put back.
    """
    backend = select_backend()
    import numpy as np

    if not hasattr(np, "infty"):
        np.infty = np.inf  # for pyrender 0.1.45 only (pyrender2 uses np.inf)
    try:
        import pyrender
    except ImportError as e:
        raise MissingDependencyError(
            f"pyrender does not import ({e}); install the render extra: pip install 'augkit[render]' "
            f"(pyrender2 and PyOpenGL 3.1.10; `make setup` does it)"
        ) from e
    return pyrender, backend
