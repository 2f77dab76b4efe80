"""CasADi functions as compiled C, cached on disk, called through ``ctypes``.

:func:`compile_function` generates C code for a ``casadi.Function`` with
CasADi's code generator, compiles it once with the system C compiler into a
shared library cached under :func:`cache_dir` (keyed by a SHA-256 of the
generated code and the compiler command, so a changed model never loads a
stale library), and returns a :class:`CompiledFunction` that calls it with
NumPy buffers via ``ctypes`` (about 1 µs of call overhead, against ~20 µs for a
Python-level ``casadi.Function`` call).

When no C compiler is present, compilation fails, or ``CDMP_NO_COMPILE=1`` is
set, the same object evaluates the interpreted ``casadi.Function`` instead
(``backend == "interpreted"``): same inputs, same outputs, slower.

Environment
-----------
``CDMP_CACHE_DIR``  where the libraries go (default ``~/.cache/cdmp``).
``CDMP_NO_COMPILE`` set to 1 to force the interpreted fallback.
``CC``              the C compiler (default ``cc``, then ``gcc``).
``CDMP_PORTABLE``   set to 1 to build without ``-march=native``.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
import threading
import warnings
from collections.abc import Callable, Sequence

import casadi as ca
import numpy as np
import numpy.typing as npt

from ..errors import CdmpWarning, CompilationError, EvaluationError, InvalidInputError
from ..progress import COMPILING, say

__all__ = ["CompiledFunction", "compile_function", "cache_dir", "compiler", "forget_loaded"]

# Hidden visibility keeps CasADi's helpers (casadi_sq, casadi_fmin, ...) out of the PLT so
# they inline; GCC_HASCLASSVISIBILITY makes CasADi mark its entry points visible.
_CFLAGS = ["-O2", "-fPIC", "-shared", "-fno-math-errno", "-fvisibility=hidden",
           "-DGCC_HASCLASSVISIBILITY"]
# Tuned for this CPU (FMA, AVX: ~20 % faster steps). The CPU is part of the cache key, so a
# cache folder shared between machines never loads a library built for another CPU; a
# compiler that rejects the flag builds without it. CDMP_PORTABLE=1 turns it off.
_NATIVE = ["-march=native"]


def _cpu_id() -> str:
    """Model name and feature flags of this CPU (Linux), else what ``platform`` knows."""
    import platform
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags", "Features"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.machine() + platform.processor()


_lock = threading.Lock()
_loaded: dict[str, CompiledFunction] = {}
#: id(fn) -> (fn, compiled): a Function object already compiled in this process is not hashed again
#: (hashing serialises it: ~4 ms for the obstacle stage's functions, paid at every set_obstacles)
_by_object: dict[int, tuple[ca.Function, CompiledFunction]] = {}
_warned = False


def forget_loaded() -> None:
    """Forget the libraries loaded in this process (and the fallback warning already given), so
    the next :func:`compile_function` looks at the disk cache and the compiler again. The
    on-disk cache is untouched. For tests, and after changing ``CC`` or ``CDMP_CACHE_DIR``."""
    global _warned
    with _lock:
        _loaded.clear()
        _by_object.clear()
        _warned = False


def cache_dir() -> str:
    """Folder of the compiled libraries (``CDMP_CACHE_DIR`` or ``~/.cache/cdmp``)."""
    d = os.environ.get("CDMP_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "cdmp")
    return d


def compiler() -> str | None:
    """The C compiler that will be used, or None when there is none."""
    for c in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


class CompiledFunction:
    """Call a CasADi function with dense NumPy arrays, compiled when possible.

    Parameters
    ----------
    fn : casadi.Function with dense inputs and outputs.
    lib_path : path of a compiled shared library exporting ``fn.name()``, or None
        for the interpreted fallback.

    Call ``f(*inputs)`` with arrays (shapes as CasADi's, column-major for matrices) to get
    a tuple of output arrays, or :meth:`call_into` with preallocated buffers in a hot loop.
    """

    def __init__(self, fn: ca.Function, lib_path: str | None = None, key: str | None = None):
        self.fn = fn
        self.key = key
        self.name = fn.name()
        self.n_in, self.n_out = fn.n_in(), fn.n_out()
        self.in_shapes = [fn.size_in(i) for i in range(self.n_in)]
        self.out_shapes = [fn.size_out(i) for i in range(self.n_out)]
        self.lib_path = lib_path
        self.backend = "interpreted"
        if lib_path is not None:
            self._load(lib_path)

    def _load(self, path):
        try:
            lib = ctypes.CDLL(path)
            f = getattr(lib, self.name)
            work = getattr(lib, self.name + "_work")
        except (OSError, AttributeError) as e:     # truncated library, or another function's
            raise CompilationError(f"cannot load {path}: {e}") from e
        if self.key is not None:                   # the library says which code it was built from
            try:
                kf = getattr(lib, self.name + "_cdmp_key")
            except AttributeError:
                raise CompilationError(f"{path} has no build key: not a library cdmp built") from None
            kf.restype = ctypes.c_char_p
            kf.argtypes = []
            if kf() != self.key.encode():
                raise CompilationError(f"{path} was built from other code (another model structure?)")
        ll = ctypes.c_longlong
        sz = [ll(), ll(), ll(), ll()]
        work(*[ctypes.byref(x) for x in sz])
        n_arg, n_res, n_iw, n_w = (int(x.value) for x in sz)
        self._lib = lib
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        self._arg = (ctypes.c_void_p * max(n_arg, self.n_in))()
        self._res = (ctypes.c_void_p * max(n_res, self.n_out))()
        f.restype = ctypes.c_int
        f.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        self._f = f
        self._iw_p = self._iw.ctypes.data
        self._w_p = self._w.ctypes.data
        self.backend = "compiled"

    def new_outputs(self) -> list[np.ndarray]:
        """Preallocated output buffers (Fortran order) for :meth:`call_into`."""
        return [np.zeros(s, order="F") for s in self.out_shapes]

    def call_into(self, inputs: Sequence[np.ndarray], outputs: Sequence[np.ndarray]) -> None:
        """Evaluate into preallocated ``outputs``; inputs must be contiguous float64 arrays.

        With the compiled backend this is one C call and no allocation.
        """
        if self.backend == "compiled":
            arg, res = self._arg, self._res
            for i, a in enumerate(inputs):
                arg[i] = a.ctypes.data
            for i, r in enumerate(outputs):
                res[i] = r.ctypes.data
            if self._f(arg, res, self._iw_p, self._w_p, 0):
                raise EvaluationError(f"{self.name}: evaluation failed (non-finite or invalid inputs)")
        else:
            outs = self.fn.call([ca.DM(np.asarray(a).reshape(s, order="F")) for a, s in
                                 zip(inputs, self.in_shapes)])
            for r, o in zip(outputs, outs):
                r[...] = np.asarray(o.full()).reshape(r.shape, order="F")

    def bind(self, inputs: Sequence[np.ndarray], outputs: Sequence[np.ndarray]) -> Callable[[], None]:
        """A zero-argument callable evaluating ``inputs`` -> ``outputs`` (fixed buffers).

        The pointers are taken once, so a call costs one C call (~0.3 µs of overhead).
        Mutate the input arrays in place between calls; never rebind them.
        """
        if self.backend != "compiled":
            return lambda: self.call_into(inputs, outputs)
        arg = (ctypes.c_void_p * len(self._arg))()
        res = (ctypes.c_void_p * len(self._res))()
        for i, a in enumerate(inputs):
            if not (a.flags.f_contiguous and a.dtype == np.float64):
                raise InvalidInputError("bind needs contiguous float64 buffers")
            arg[i] = a.ctypes.data
        for i, r in enumerate(outputs):
            res[i] = r.ctypes.data
        iw = np.zeros_like(self._iw)
        w = np.zeros_like(self._w)
        keep = (inputs, outputs, iw, w)   # keep the buffers alive with the closure
        f, iwp, wp = self._f, iw.ctypes.data, w.ctypes.data

        def call(_keep=keep):
            if f(arg, res, iwp, wp, 0):
                raise EvaluationError(f"{self.name}: evaluation failed (non-finite or invalid inputs)")
        return call

    def __call__(self, *inputs: npt.ArrayLike) -> tuple[np.ndarray, ...]:
        ins = []
        for a, s in zip(inputs, self.in_shapes):
            a = np.asarray(a, dtype=float)
            if a.size != s[0] * s[1]:
                if a.size == 1:
                    a = np.full(s, float(a.ravel()[0]))
                else:
                    raise InvalidInputError(f"{self.name}: input of size {a.size}, expected {s}")
            ins.append(np.asfortranarray(a.reshape(s, order="F")))
        outs = self.new_outputs()
        self.call_into(ins, outs)
        return tuple(outs)


#: exp(a) for a below this is taken as 0 in generated code (exp(-40) = 4.2e-18).
EXP_CUTOFF = -40.0
_EXP_DEF = (b"\n/* cdmp: the RBF terms below exp(-40) relative to the largest one (which\n"
            b"   the model makes exactly 1) are dropped: below double precision, and it\n"
            b"   skips most of the basis' exp calls, the bulk of a step's cost. */\n"
            b"static inline double cdmp_exp(double a) { return a < %r ? 0.0 : exp(a); }\n"
            % EXP_CUTOFF)


def _truncate_exp(code: bytes) -> bytes:
    """Route the generated code's ``exp`` calls through :data:`EXP_CUTOFF`.

    In the model, ``exp`` appears only in the RBF basis (quaternion maps use sin/cos).
    The normalised basis is shifted so its largest term is 1: a dropped term changes the
    forcing term by less than N * 4e-18 relative to the weights. The paper's plain basis
    loses terms below 4.2e-18 absolute.
    """
    code = re.sub(rb"(?<![A-Za-z0-9_])exp\(", b"cdmp_exp(", code)
    # casadi_fmin calls libm's fmin (NaN-ignoring, not inlined): a plain comparison is an
    # instruction; the model takes minima only of finite RBF exponents.
    code = code.replace(b"return fmin(x, y);", b"return x<y ? x : y;")
    head = code.find(b"#include <math.h>")
    if head < 0:
        return code.replace(b"cdmp_exp(", b"exp(")   # unexpected layout: leave it exact
    end = code.index(b"\n", head) + 1
    return code[:end] + _EXP_DEF + code[end:]


def _build_library(fn: ca.Function, cc: str) -> tuple[str, str, bool]:
    """``(library path, build key, freshly built)``: the cached library of ``fn``'s generated
    code for this compiler, flags and CPU, built when missing. The key (a hash of all of that)
    is compiled into the library as ``<name>_cdmp_key()``, so a load can check it."""
    with tempfile.TemporaryDirectory(prefix="cdmp-cg-") as tmp:
        cname = fn.name() + ".c"
        cg = ca.CodeGenerator(cname, {"with_header": False, "casadi_int": "long long"})
        cg.add(fn)
        cg.generate(tmp + os.sep)
        src = os.path.join(tmp, cname)
        with open(src, "rb") as f:
            code = _truncate_exp(f.read())
        native = [] if os.environ.get("CDMP_PORTABLE", "") in ("1", "true", "yes") else _NATIVE
        flags = _CFLAGS + native
        key = hashlib.sha256(_LAYOUT_TAG + code + " ".join([cc] + flags).encode() + ca.__version__.encode()
                             + (_cpu_id().encode() if native else b""))
        folder = cache_dir()
        keyhex = key.hexdigest()[:20]
        lib = os.path.join(folder, f"{fn.name()}_{keyhex}.so")
        if os.path.exists(lib):
            return lib, keyhex, False
        say(f"{COMPILING}{fn.name()} to C with {os.path.basename(cc)} (once; cached in {folder})")
        with open(src, "wb") as f:
            f.write(code + _KEY_FUNCTION % (fn.name().encode(), keyhex.encode()))
        os.makedirs(folder, exist_ok=True)
        out_tmp = os.path.join(tmp, "out.so")
        r = subprocess.run([cc, *flags, "-o", out_tmp, src, "-lm"], capture_output=True, text=True)
        if r.returncode != 0 and native:
            r = subprocess.run([cc, *_CFLAGS, "-o", out_tmp, src, "-lm"], capture_output=True, text=True)
        if r.returncode != 0:
            raise CompilationError(f"{cc} failed: {r.stderr[-2000:]}")
        final_tmp = lib + f".{os.getpid()}.tmp"
        shutil.copyfile(out_tmp, final_tmp)
        os.replace(final_tmp, lib)       # atomic: concurrent builders never see half a library
        return lib, keyhex, True


#: Bump when the library layout changes (v1: the build key is compiled in), so older cached
#: libraries are not mistaken for broken ones.
_LAYOUT_TAG = b"cdmp-lib-v1\n"
_KEY_FUNCTION = (b'\n__attribute__((visibility("default"))) const char* %s_cdmp_key(void) '
                 b'{ return "%s"; }\n')


def _load_verified(fn: ca.Function, cc: str) -> CompiledFunction:
    """Load ``fn``'s cached library, checking its symbols and build key; a broken or foreign
    cached library is rebuilt, once, with a warning."""
    lib, key, fresh = _build_library(fn, cc)
    try:
        return CompiledFunction(fn, lib, key)
    except CompilationError as e:
        if fresh:
            raise
        warnings.warn(f"cdmp: the cached library {lib} is broken ({e}); rebuilding it", CdmpWarning,
                      stacklevel=3)
    try:
        os.remove(lib)
    except OSError:
        pass
    lib, key, _ = _build_library(fn, cc)
    # load a private copy: this process may still map the bad file under the same path
    private = f"{lib}.{os.getpid()}-{id(fn)}.so"
    shutil.copyfile(lib, private)
    try:
        return CompiledFunction(fn, private, key)
    finally:
        os.remove(private)


def compile_function(fn: ca.Function, compile: bool | None = None) -> CompiledFunction:
    """Compiled (or, failing that, interpreted) callable for ``fn``; cached per process and on disk.

    Parameters
    ----------
    fn : casadi.Function
    compile : force (True) or forbid (False) compilation; default (None): compile unless
        ``CDMP_NO_COMPILE=1``, falling back to interpreted code (one warning) when no C
        compiler is found or compilation fails.

    Raises
    ------
    CompilationError : ``compile=True`` and the code could not be compiled or loaded.
    """
    global _warned
    forced = compile is True
    if compile is None:
        compile = os.environ.get("CDMP_NO_COMPILE", "") not in ("1", "true", "yes")
    given = fn
    hit = _by_object.get(id(given)) if compile else None
    if hit is not None and hit[0] is given and (not forced or hit[1].backend == "compiled"):
        return hit[1]
    if not all(fn.sparsity_out(i).is_dense() for i in range(fn.n_out())):
        # the output buffers here are dense: structural zeros (e.g. of a diagonal matrix) are
        # written out
        ins = fn.mx_in()
        fn = ca.Function(fn.name(), ins, [ca.densify(o) for o in fn.call(ins)],
                         fn.name_in(), fn.name_out())
    if not compile:
        return CompiledFunction(fn, None)
    key = fn.name() + ":" + hashlib.sha256(fn.serialize().encode()).hexdigest()
    with _lock:
        if key in _loaded:
            _by_object[id(given)] = (given, _loaded[key])
            return _loaded[key]
        cc = compiler()
        try:
            if cc is None:
                raise CompilationError("no C compiler found (set CC or install gcc)")
            cf = _load_verified(fn, cc)
        except (CompilationError, RuntimeError, OSError) as e:
            if forced:
                raise e if isinstance(e, CompilationError) else CompilationError(
                    f"cannot compile or load {fn.name()}: {e}") from e
            if not _warned:
                warnings.warn(f"cdmp: using interpreted CasADi functions (slower): {e}",
                              CdmpWarning, stacklevel=2)
                _warned = True
            cf = CompiledFunction(fn, None)
        _loaded[key] = cf
        _by_object[id(given)] = (given, cf)
        return cf
