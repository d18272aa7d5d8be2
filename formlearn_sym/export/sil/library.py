"""The firmware library on the host: a CasADi-generated C function called through ctypes.

:class:`FirmwareLibrary` loads a host build of ``fl_firmware.c`` (or its single-precision
unit) and hands out :class:`CFunction` objects, each with its own work arrays allocated
once by the caller, exactly as the firmware does statically on the vehicle.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

__all__ = ["CFunction", "FirmwareLibrary"]

_casadi_int = ctypes.c_longlong


class CFunction:
    """A CasADi-generated C function called through ctypes, with its own work arrays.

    Parameters
    ----------
    lib : ctypes.CDLL
        Library holding the generated code (host build, ``casadi_int = long long``).
    name : str
        C name of the function.
    real : {numpy.float64, numpy.float32}
        ``casadi_real`` of the build.

    Notes
    -----
    Inputs are copied into preallocated buffers and outputs returned as fresh arrays
    (column-major, shaped like the CasADi outputs); work arrays (``iw``, ``w``) are
    allocated once here, by the caller, as the firmware does statically.
    """

    def __init__(self, lib: ctypes.CDLL, name: str, real=np.float64):
        self.name = name
        self.real = np.dtype(real)
        ct = ctypes.c_double if self.real == np.float64 else ctypes.c_float
        self._ptr = ctypes.POINTER(ct)
        f = getattr(lib, name)
        f.restype = ctypes.c_int
        f.argtypes = [ctypes.POINTER(self._ptr), ctypes.POINTER(self._ptr),
                      ctypes.POINTER(_casadi_int), self._ptr, ctypes.c_int]
        self._f = f
        for suffix, res in (("_n_in", _casadi_int), ("_n_out", _casadi_int)):
            getattr(lib, name + suffix).restype = res
        sp_in = getattr(lib, name + "_sparsity_in")
        sp_out = getattr(lib, name + "_sparsity_out")
        for sp in (sp_in, sp_out):
            sp.restype = ctypes.POINTER(_casadi_int)
            sp.argtypes = [_casadi_int]
        self.n_in = int(getattr(lib, name + "_n_in")())
        self.n_out = int(getattr(lib, name + "_n_out")())
        self.shape_in = [self._shape(sp_in(k)) for k in range(self.n_in)]
        self.shape_out = [self._shape(sp_out(k)) for k in range(self.n_out)]
        sizes = [_casadi_int() for _ in range(4)]
        work = getattr(lib, name + "_work")
        work.argtypes = [ctypes.POINTER(_casadi_int)] * 4
        work(*[ctypes.byref(s) for s in sizes])
        self.sz_arg, self.sz_res, self.sz_iw, self.sz_w = (int(s.value) for s in sizes)
        self._in = [np.zeros(r * c, self.real) for r, c in self.shape_in]
        self._out = [np.zeros(r * c, self.real) for r, c in self.shape_out]
        self._iw = np.zeros(max(1, self.sz_iw), np.int64)
        self._w = np.zeros(max(1, self.sz_w), self.real)
        self._arg = (self._ptr * max(1, self.sz_arg))()
        self._res = (self._ptr * max(1, self.sz_res))()
        for k, b in enumerate(self._in):
            self._arg[k] = b.ctypes.data_as(self._ptr)
        for k, b in enumerate(self._out):
            self._res[k] = b.ctypes.data_as(self._ptr)
        self._iw_p = self._iw.ctypes.data_as(ctypes.POINTER(_casadi_int))
        self._w_p = self._w.ctypes.data_as(self._ptr)

    @staticmethod
    def _shape(sp) -> tuple[int, int]:
        nrow, ncol, dense = int(sp[0]), int(sp[1]), int(sp[2])
        if dense != 1:
            raise ValueError("CFunction supports dense inputs and outputs only")
        return nrow, ncol

    def __call__(self, *inputs) -> tuple[np.ndarray, ...]:
        """Evaluate; inputs in the Function's order (arrays, column-major layout)."""
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs, got {len(inputs)}")
        for buf, x in zip(self._in, inputs):
            buf[:] = np.asarray(x).ravel(order="F")
        if self._f(self._arg, self._res, self._iw_p, self._w_p, 0) != 0:
            raise RuntimeError(f"{self.name} returned an error")
        return tuple(b.reshape(shape, order="F").copy() for b, shape in
                     zip(self._out, self.shape_out))


class FirmwareLibrary:
    """A host build of ``fl_firmware.c`` (or the ``fl32_`` single-precision unit).

    Parameters
    ----------
    path : str or Path
        Shared library (:func:`formlearn_sym.export.build.build_shared`).
    precision : {"double", "single"}
        Which unit it holds: C names ``fl_*`` (double) or ``fl32_*`` (float).
    """

    def __init__(self, path: str | Path, precision: str = "double"):
        if precision not in ("double", "single"):
            raise ValueError(f"precision must be 'double' or 'single', got {precision!r}")
        self.path = Path(path)
        self.precision = precision
        self.prefix = "fl" if precision == "double" else "fl32"
        self.real = np.float64 if precision == "double" else np.float32
        self._lib = ctypes.CDLL(str(self.path))

    def function(self, name: str) -> CFunction:
        """The C function ``<prefix>_<name>`` (e.g. ``step_learning_3``, ``message``)."""
        return CFunction(self._lib, f"{self.prefix}_{name}", self.real)
