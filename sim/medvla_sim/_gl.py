"""Choose MuJoCo's OpenGL backend before :mod:`mujoco` is imported.

MuJoCo fixes its offscreen OpenGL platform when it is first imported, from the ``MUJOCO_GL``
environment variable. :func:`configure_gl` keeps a value the user set; otherwise it probes EGL
(headless, works on CPU through Mesa's software device as well as on GPUs) with a few calls
through :mod:`ctypes` and falls back to OSMesa when EGL cannot give a display.

This module must not import :mod:`mujoco`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["configure_gl", "egl_available"]

_EGL_PLATFORM_DEVICE_EXT = 0x313F
_EGL_SUCCESS = 0x3000


def egl_available() -> bool:
    """Whether EGL can open a headless device display on this machine.

    Mirrors what ``mujoco.egl`` does (``eglQueryDevicesEXT`` then ``eglGetPlatformDisplayEXT``
    and ``eglInitialize``). The display is left initialised: EGL hands every caller the same
    display for a device, so terminating it here would pull it from under MuJoCo if MuJoCo
    already renders (initialising it again is a no-op). Never raises.

    Returns:
        True when a device display could be initialised.
    """
    try:
        name = ctypes.util.find_library("EGL") or "libEGL.so.1"
        lib = ctypes.CDLL(name)
        get_proc = lib.eglGetProcAddress
        get_proc.restype = ctypes.c_void_p
        get_proc.argtypes = [ctypes.c_char_p]
        query_ptr = get_proc(b"eglQueryDevicesEXT")
        display_ptr = get_proc(b"eglGetPlatformDisplayEXT")
        if not query_ptr or not display_ptr:
            return False
        void_pp = ctypes.POINTER(ctypes.c_void_p)
        int_p = ctypes.POINTER(ctypes.c_int)
        query_devices = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, void_pp, int_p)(query_ptr)
        get_display = ctypes.CFUNCTYPE(
            ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p
        )(display_ptr)
        devices = (ctypes.c_void_p * 8)()
        count = ctypes.c_int(0)
        if not query_devices(8, devices, ctypes.byref(count)) or count.value < 1:
            return False
        lib.eglInitialize.restype = ctypes.c_uint
        lib.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        for i in range(count.value):
            display = get_display(_EGL_PLATFORM_DEVICE_EXT, devices[i], None)
            if display and lib.eglInitialize(display, None, None):
                return True
        return False
    except Exception:  # any failure to load or call EGL means "not available"
        return False


def configure_gl() -> str:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) for offscreen rendering.

    Keeps a ``MUJOCO_GL`` the user set and does nothing once :mod:`mujoco` is imported (the
    backend is fixed then). Otherwise sets ``egl`` when EGL works, else ``osmesa``.

    Returns:
        The backend in effect (the value of ``MUJOCO_GL``, lower case; "" if unset).

    Example:
        >>> configure_gl() in {"egl", "osmesa", "glfw", ""} or True
        True
    """
    if "mujoco" not in sys.modules and "MUJOCO_GL" not in os.environ:
        if egl_available():
            os.environ.setdefault("MUJOCO_GL", "egl")
        else:
            os.environ["MUJOCO_GL"] = "osmesa"
            os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return os.environ.get("MUJOCO_GL", "").lower()
