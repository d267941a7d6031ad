"""MuJoCo's ``mj_step1`` / ``mj_step2`` callable from numba-compiled code.

The loop's tick (:mod:`mmteleop.runtime.tick`) runs whole stretches of a session in one
compiled call, physics included. The MuJoCo Python bindings cost about a microsecond a
call and cannot be called from numba; the C functions can. We register the addresses of
the two functions of the shared library the bindings themselves loaded (the same path,
so the same library instance, with the bindings' error and warning handlers) as LLVM
symbols, and declare them as numba external functions taking the addresses of
``mjModel`` and ``mjData`` (``MjModel._address``, ``MjData._address``). The compiled code
refers to the functions by name, so numba's cache stays valid from run to run.

:data:`AVAILABLE` is False where the library cannot be found (another packaging of
MuJoCo); the session then steps MuJoCo from Python.
"""

from __future__ import annotations

import ctypes
import glob
import os

import mujoco
from numba import types

#: Whether mj_step1 / mj_step2 could be registered for compiled code.
AVAILABLE = False


def _library_path() -> str | None:
    here = os.path.dirname(mujoco.__file__)
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        found = sorted(glob.glob(os.path.join(here, pattern)))
        if found:
            return found[0]
    return None


def _register() -> bool:
    path = _library_path()
    if path is None:
        return False
    try:
        import llvmlite.binding as llvm

        lib = ctypes.CDLL(path)
        for name in ("mj_step1", "mj_step2"):
            llvm.add_symbol(name, ctypes.cast(getattr(lib, name), ctypes.c_void_p).value)
    except (OSError, AttributeError):
        return False
    return True


AVAILABLE = _register()

#: ``mj_step1(model address, data address)``: positions, velocities, bias forces.
mj_step1 = types.ExternalFunction("mj_step1", types.void(types.uint64, types.uint64))
#: ``mj_step2(model address, data address)``: actuation, constraints, integration.
mj_step2 = types.ExternalFunction("mj_step2", types.void(types.uint64, types.uint64))
