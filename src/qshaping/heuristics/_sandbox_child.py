"""Child side of the heuristic sandbox. Run as a script: ``python -I -B _sandbox_child.py WORKDIR``.

This file is started by :func:`qshaping.heuristics.sandbox.run_program` in a fresh process; it is never
imported by the training process. It deliberately imports nothing from qshaping (``-I`` keeps the script's
folder and the user's site off ``sys.path``), only the standard library and numpy.

Protocol (all files live in WORKDIR, written by the parent unless noted):
    config.json   seed, limits, the runtime allow-lists, whether runtime guards are on, uid/gid to drop to
    program.py    the untrusted program text
    states.npy    float64 (N, obs_dim) states, read with allow_pickle=False
    status.json   written by this child: {"ok": true, ...} or {"ok": false, "reason": ..., "message": ...}
    result.npz    written by this child on success: the six arrays as float64, uncompressed
    stdout.txt / stderr.txt   the child's fds 1 and 2 (opened by the parent)

Order of events: pre-import every module the program may use and numpy's lazily imported helpers (so that
no file has to be opened and no module imported later); read inputs and open the two output files; warm numpy
up (call each common array method, printing, error path, linalg, fft and random once, so that numpy caches
its lazy look-ups before the guards exist); set the rlimits; drop root privileges (to nobody) if running as
root; install the seccomp system-call filter (x86_64); install the run-time guards (restricted builtins,
module proxies, an import allow-list and an audit hook that refuses file/network/process operations); run
the program; convert its return value to plain
float64 arrays while the guards are still on; write the results through the already-open descriptors and
leave with ``os._exit`` so that no finaliser of the program's objects runs afterwards.
"""

from __future__ import annotations

import builtins
import errno
import gc
import importlib
import io
import json
import math
import os
import random
import resource
import sys
import traceback
import types
import warnings

# Everything a program may import, imported now: the program's restricted import only hands out proxies of
# modules already in sys.modules, and nothing has to be read from disk once the program runs.
import collections  # noqa: F401
import collections.abc  # noqa: F401
import dataclasses  # noqa: F401
import functools  # noqa: F401
import itertools  # noqa: F401
import typing  # noqa: F401

import numpy as np
import numpy.dtypes  # noqa: F401
import numpy.exceptions  # noqa: F401
import numpy.fft  # noqa: F401
import numpy.linalg  # noqa: F401
import numpy.polynomial  # noqa: F401
import numpy.random  # noqa: F401

# Modules that library code imports lazily (a fresh import would be refused by the audit hook), and what
# np.savez needs to write the result.
import bisect  # noqa: F401
import copy  # noqa: F401
import heapq  # noqa: F401
import inspect  # noqa: F401
import linecache  # noqa: F401
import numbers  # noqa: F401
import operator  # noqa: F401
import re  # noqa: F401
import reprlib  # noqa: F401
import string  # noqa: F401
import textwrap  # noqa: F401
import weakref  # noqa: F401
import zipfile  # noqa: F401

# numpy's private helper modules that its C code imports by name on first use: ndarray.min/max/sum/prod/mean/
# var/std/any/all/ptp/clip forward to numpy.core._methods, failing ufuncs and allocations build their exceptions
# from numpy.core._exceptions, dtype strings and repr use numpy.core._dtype / _internal, printing uses
# numpy.core.arrayprint. The C code fetches them through PyImport_Import, i.e. through the __import__ of the
# frame that is running - the program's restricted one once it runs, which refuses numpy.core.* - so they are
# imported here, and _warm_up_numpy() runs each of those paths once before the guards go on, so that numpy has
# cached what it looked up and the program's later use imports nothing.
_NUMPY_CORE = "numpy._core" if int(np.__version__.split(".")[0]) >= 2 else "numpy.core"
for _helper in ("_methods", "_exceptions", "_internal", "_dtype", "_ufunc_config", "arrayprint", "numeric",
                "fromnumeric", "multiarray", "umath"):
    try:
        importlib.import_module(f"{_NUMPY_CORE}.{_helper}")
    except ImportError:  # a numpy release without this helper: nothing to pre-import
        pass
del _helper

PROGRAM_FILENAME = "<heuristic>"
ARRAY_KEYS = ("good_states", "good_actions", "good_q", "bad_states", "bad_actions", "bad_q")
MB = 1024 * 1024


class SandboxViolation(PermissionError):
    """Raised inside the child when the program attempts a refused operation (an OSError, so that library
    code that tolerates unreadable files keeps working)."""


class SandboxImportError(ImportError):
    """Raised by the restricted ``__import__`` for a module outside the allow-list."""


class OutputTooLarge(OSError):
    """Raised when the program prints more than the output cap."""


class _Finish(Exception):
    """Internal: carries the final status out of the program phase."""

    def __init__(self, reason: str, message: str):
        super().__init__(reason, message)
        self.reason = reason
        self.message = message


# --------------------------------------------------------------------------------------------------------
# Guard state. Kept in a module global that the program cannot reach: the program runs with its own globals
# and restricted builtins, and frame or ``__globals__`` access is refused statically and by the audit hook.
# --------------------------------------------------------------------------------------------------------
_STATE = {"phase": "setup", "violation": None}


def _record(reason: str, message: str) -> None:
    """Remember the first violation of the program phase (the program may catch the exception)."""
    if _STATE["phase"] == "program" and _STATE["violation"] is None:
        _STATE["violation"] = (reason, message)


_DENIED_EVENT_PREFIXES = (
    "os.", "shutil.", "subprocess.", "socket.", "ctypes.", "mmap.", "pty.", "fcntl.", "resource.", "signal.",
    "syslog.", "sqlite3.", "urllib.", "http.", "ftplib.", "smtplib.", "poplib.", "imaplib.", "nntplib.",
    "telnetlib.", "webbrowser.", "glob.", "tempfile.", "winreg.", "msvcrt.", "_winapi.", "cpython.",
    "marshal.", "pickle.", "gc.", "sys.set", "sys._current", "sys.addaudithook",
)
_DENIED_EVENTS = frozenset({
    "open", "import", "exec_module", "code.__new__", "function.__new__", "builtins.input", "builtins.breakpoint",
    "sys.settrace", "sys.setprofile",
})
# Attribute assignments the audit hook refuses (object.__setattr__ is also raised for every class attribute
# assignment, which dataclasses need, so only these names are refused).
_DENIED_SETATTR = frozenset({"__code__", "__class__", "__bases__", "__globals__", "__builtins__"})
_FRAME_ATTRIBUTES = frozenset({"gi_frame", "cr_frame", "ag_frame", "tb_frame", "f_back", "gi_code", "cr_code",
                               "ag_code", "f_code"})


def _audit_hook(event: str, args: tuple) -> None:
    """Refuse file, network, process, import and introspection operations once the program may run."""
    phase = _STATE["phase"]
    if phase == "setup":
        return
    denied = event in _DENIED_EVENTS or event.startswith(_DENIED_EVENT_PREFIXES)
    if event == "object.__getattr__":
        # Frames and generator/traceback internals lead to the trusted runner's globals.
        denied = phase == "program" and len(args) > 1 and args[1] in _FRAME_ATTRIBUTES
    elif event in ("object.__setattr__", "object.__delattr__"):
        denied = len(args) > 1 and args[1] in _DENIED_SETATTR
    if not denied:
        return
    shown = ", ".join(repr(a)[:80] for a in args[:3])
    message = f"forbidden operation: {event}({shown})"
    _record("forbidden_operation", message)
    raise SandboxViolation(errno.EPERM, message)


# --------------------------------------------------------------------------------------------------------
# Restricted builtins and module proxies.
# --------------------------------------------------------------------------------------------------------
SAFE_BUILTINS = (
    "abs", "all", "any", "ascii", "bin", "bool", "bytearray", "bytes", "callable", "chr", "classmethod",
    "complex", "dict", "divmod", "enumerate", "filter", "float", "format", "frozenset", "hasattr", "hash",
    "hex", "id", "int", "isinstance", "issubclass", "iter", "len", "list", "map", "max", "min", "next",
    "object", "oct", "ord", "pow", "print", "property", "range", "repr", "reversed", "round", "set", "slice",
    "sorted", "staticmethod", "str", "sum", "super", "tuple", "type", "zip", "Ellipsis", "NotImplemented",
    "False", "True", "None", "__build_class__",
    "ArithmeticError", "AssertionError", "AttributeError", "BaseException", "DeprecationWarning", "EOFError",
    "Exception", "FloatingPointError", "GeneratorExit", "IndexError", "KeyError", "LookupError", "MemoryError",
    "NameError", "NotImplementedError", "OverflowError", "RecursionError", "RuntimeError", "RuntimeWarning",
    "StopIteration", "StopAsyncIteration", "TypeError", "UnboundLocalError", "UserWarning", "ValueError",
    "Warning", "ZeroDivisionError",
)


def _forbidden_builtin(name: str):
    """A stand-in for a refused builtin or module function: calling it records ``forbidden_name`` and raises."""

    def stub(*args, **kwargs):
        message = f"forbidden name: {name}() is not available in the sandbox"
        _record("forbidden_name", message)
        raise SandboxViolation(errno.EPERM, message)

    stub.__name__ = name
    return stub


def _make_proxy(real: types.ModuleType, name: str, allowed_modules: frozenset, forbidden: frozenset,
                memo: dict) -> types.ModuleType:
    """A module object holding the public names of ``real`` minus the deny-list (allowed submodules proxied).

    The names are everything the module itself defines - its ``__dict__``, which is what ``dir()`` lists for
    a module, not a public listing such as ``__all__`` (numpy's leaves out ``np.abs``, ``np.min``,
    ``np.round``, ``np.pi``, ``np.newaxis``, ...) - and never what a module-level ``__getattr__`` would make
    on demand (numpy's imports ``numpy.testing`` or raises for removed names). Left out: names starting with
    ``_``, submodules outside ``allowed_modules`` and the deny-list ``forbidden`` (file I/O, ctypes, memmap,
    ``lib``, ``core``, ...): a refused function is replaced by a stub that reports ``forbidden_name`` when
    called, a refused class, module or value is absent.
    """
    if name in memo:
        return memo[name]
    proxy = types.ModuleType(name, vars(real).get("__doc__"))
    memo[name] = proxy
    for attr, value in list(vars(real).items()):
        if type(attr) is not str or attr.startswith("_"):
            continue
        if attr in forbidden:
            if callable(value) and not isinstance(value, (type, types.ModuleType)):
                setattr(proxy, attr, _forbidden_builtin(f"{name}.{attr}"))
            continue
        if isinstance(value, types.ModuleType):
            sub = f"{name}.{attr}"
            if sub in allowed_modules:
                setattr(proxy, attr, _make_proxy(value, sub, allowed_modules, forbidden, memo))
            continue
        setattr(proxy, attr, value)
    return proxy


def _build_guarded_builtins(allowed_modules: frozenset, forbidden_attrs: frozenset,
                            forbidden_builtins: list) -> dict:
    """The ``__builtins__`` dict the program runs with: safe builtins, stubs, and a restricted importer."""
    memo: dict = {}
    for mod_name in sorted(allowed_modules, key=lambda m: m.count(".")):
        if mod_name in sys.modules:
            _make_proxy(sys.modules[mod_name], mod_name, allowed_modules, forbidden_attrs, memo)
            # An allowed submodule that its parent only offers lazily (not in the parent's __dict__) is still
            # reachable as an attribute of the parent's proxy.
            parent, _, child = mod_name.rpartition(".")
            if parent in memo and child not in vars(memo[parent]):
                setattr(memo[parent], child, memo[mod_name])

    def restricted_import(name, globals=None, locals=None, fromlist=(), level=0):
        if level == 0 and type(fromlist) is list and not fromlist and name in sys.modules \
                and name not in allowed_modules:
            # PyImport_Import, called by C code (numpy) while the program's frame is current: it ignores the
            # return value and takes the module from sys.modules itself. A program imitating the call gets None.
            # Most such look-ups (ndarray.min/max/sum/..., exception types) are cached by numpy during
            # _warm_up_numpy() and never get here; the rest (numpy re-imports numpy.core._dtype for every
            # str()/repr() of a dtype) only ever reach modules that are already loaded.
            return None
        if level != 0 or name not in allowed_modules or name not in memo:
            message = f"forbidden import: {name!r} is not in the sandbox allow-list" if level == 0 \
                else "forbidden import: relative imports are not allowed"
            _record("forbidden_import", message)
            raise SandboxImportError(message)
        if fromlist:
            for item in fromlist:
                if item == "*" or item.startswith("_") or item in forbidden_attrs:
                    message = f"forbidden import: 'from {name} import {item}'"
                    _record("forbidden_import", message)
                    raise SandboxImportError(message)
            return memo[name]
        return memo[name.split(".")[0]]

    table = {n: getattr(builtins, n) for n in SAFE_BUILTINS if hasattr(builtins, n)}
    for n in forbidden_builtins:
        if n not in table:
            table[n] = _forbidden_builtin(n)
    table["__import__"] = restricted_import
    return table


class _CappedStream(io.TextIOBase):
    """stdout/stderr for the program: passes text through until ``cap`` characters, then refuses."""

    def __init__(self, target, cap: int):
        self._target = target
        self._cap = cap
        self._written = 0

    def writable(self) -> bool:
        return True

    def write(self, s) -> int:
        s = str(s)
        self._written += len(s)
        if self._written > self._cap:
            message = f"output too large: the program printed more than {self._cap // MB} MB"
            if _STATE["violation"] is None and _STATE["phase"] == "program":
                _STATE["violation"] = ("output_too_large", message)
            raise OutputTooLarge(errno.EFBIG, message)
        self._target.write(s)
        return len(s)

    def flush(self) -> None:
        self._target.flush()


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Print warnings without reading source files (linecache would open them)."""
    try:
        sys.stderr.write(f"{getattr(category, '__name__', 'Warning')}: {message} (line {lineno})\n")
    except Exception:
        pass


# --------------------------------------------------------------------------------------------------------
# numpy warm-up.
# --------------------------------------------------------------------------------------------------------
def _warm_up_numpy() -> None:
    """Run numpy's lazily initialised code paths once, while nothing is guarded yet.

    numpy's C code looks its Python helpers up on first use (ndarray.min/max/sum/mean/std/... call
    ``numpy.core._methods``, a failing ufunc or allocation builds its exception from
    ``numpy.core._exceptions``, dtype repr and dtype strings use ``numpy.core._dtype`` / ``_internal``) through
    ``PyImport_Import``, i.e. the ``__import__`` of whatever frame is running, and keeps the result in a
    per-call-site cache. Going through every common path here fills those caches, so that the program's use of
    them needs no import (which its restricted ``__import__`` and the audit hook would refuse). The legacy
    global generator and the ``random`` module are seeded afterwards, so this does not change the program's
    random numbers; numpy's error state and the warning filters are restored on leaving.
    """
    f = np.arange(1.0, 7.0).reshape(2, 3)
    i = np.arange(6).reshape(2, 3)
    s = np.float64(1.5)
    rng = np.random.default_rng(0)
    spd = np.array([[2.0, 0.5], [0.5, 1.0]])
    methods = ("min", "max", "sum", "prod", "mean", "var", "std", "any", "all", "ptp", "argmin", "argmax",
               "cumsum", "cumprod", "round", "nonzero", "tolist", "item", "copy", "ravel", "flatten", "squeeze",
               "conj", "transpose")
    # Array and scalar methods without arguments (most forward to numpy.core._methods), then groups of calls
    # that succeed, then error paths that raise on purpose (their exception types are cached too).
    steps = [lambda a=a, m=m: getattr(a, m)() for a in (f, i, s, np.float32(2.0), np.int64(2), np.bool_(True))
             for m in methods]
    steps += [
        lambda: [f.min(axis=1), f.max(axis=0, keepdims=True), f.sum(axis=-1), f.mean(axis=(0, 1)), f.std(ddof=1),
                 f.var(axis=0), i.prod(axis=1), i.any(axis=0), i.all(axis=1), f.ptp(axis=0),
                 f.max(initial=0.0), f.sum(where=f > 2), i.mean(), i.std(), f.round(2), s.round(1)],
        lambda: [f.clip(2, 5), f.clip(min=2), i.clip(0, 3), s.clip(0, 1), np.clip(f, 0, 1), np.clip(i, 1, 2)],
        lambda: [f.astype(np.float32), f.astype(int), f.astype("float32"), i.astype(bool), s.astype(np.int64),
                 f.reshape(-1), f.reshape(3, 2), f.T, f.dot(f.T), f @ f.T, f.argsort(), np.sort(f, axis=0),
                 f.repeat(2), f.take([0]), f[0].searchsorted(2.0), f.diagonal(), f.trace(), f.view(np.int64),
                 f.copy().fill(0.0), f.tobytes(), f.cumsum(axis=0)],
        # printing, dtype strings and structured dtypes
        lambda: [str(f), repr(f), str(i), repr(s), str(s), format(s, ".2f"), f"{f[0, 0]:.3e}", str(f.dtype),
                 repr(f.dtype), np.array2string(f, precision=2), np.array_repr(f), str(np.float32(1.5)),
                 repr(np.int64(3)), str(np.bool_(True)), repr(np.array([], dtype=np.float64)),
                 repr(np.array(["a"])), str(np.array([1j]))],
        lambda: [np.dtype("f8,i4"), np.dtype([("a", "f8"), ("b", "i4")]), repr(np.dtype([("a", "f8")])),
                 np.zeros(2, dtype=[("a", "f8"), ("b", "i4")])["a"], np.dtype("<f4").str, np.asarray(bytearray(8)),
                 np.frombuffer(b"\0" * 8), np.array([1, 2.5, True]), np.array([[1.0, 2.0], [3.0, 4.0]])],
        # error paths: each raises
        lambda: np.ones(2) + np.ones(3),
        lambda: np.ones(2).sum(axis=2),
        lambda: np.add(np.ones(2), "a"),
        lambda: np.add(np.ones(2), 1.5, out=np.ones(2, dtype=np.int64)),
        lambda: operator.iadd(np.ones(2, dtype=np.int64), 1.5),
        lambda: np.empty(2**62, dtype=np.uint8),  # more than any address space: _ArrayMemoryError
        lambda: np.ones(3).reshape(2, 2),
        lambda: np.array([[1.0, 2.0], [3.0]]),
        lambda: np.array([1j]).astype(float),  # ComplexWarning
        lambda: np.linalg.inv(np.zeros((2, 2))),
        lambda: np.int64(2) ** -1,
        lambda: np.arange(3)[5],
        # numpy functions implemented in Python (first calls import nothing new, but are cheap to cache)
        lambda: [np.abs(f), np.min(f), np.max(f, axis=0), np.amin(f), np.amax(f), np.round(f, 1), np.around(s),
                 np.sum(f), np.mean(f, axis=0), np.std(f), np.var(f), np.median(f), np.percentile(f, 50),
                 np.quantile(f, [0.25, 0.75]), np.average(f, weights=f), np.cumsum(f), np.argmax(f), np.argmin(f),
                 np.where(f > 2, f, 0), np.nonzero(f > 2), np.argwhere(f > 2), np.unique(i), np.isin(i, [1]),
                 np.concatenate([f, f]), np.stack([f, f]), np.vstack([f, f]), np.hstack([f, f]),
                 np.column_stack([f[0], f[1]]), np.tile(f, 2), np.repeat(f, 2, axis=0), np.split(f, 3, axis=1),
                 np.meshgrid(f[0], f[1]), np.linspace(0, 1, 5), np.arange(3), np.diff(f), np.gradient(f[0]),
                 np.cross(f[0], f[1]), np.outer(f[0], f[1]), np.einsum("ij,kj->ik", f, f), np.interp(1.5, f[0], f[1]),
                 np.histogram(f), np.digitize(f, [2.0]), np.bincount([0, 1]), np.isclose(f, f), np.allclose(f, f),
                 np.nan_to_num(f), np.nanmean(f), np.nanmax(f), np.nanmin(f), np.sign(f), np.arctan2(f, f),
                 np.hypot(f, f), np.convolve(f[0], f[1]), np.polyfit(f[0], f[1], 1), np.polyval([1.0, 2.0], f),
                 np.roots([1.0, -3.0, 2.0]), np.trapz(f[0]), np.cov(f), np.corrcoef(f), np.pad(f, 1), np.roll(f, 1),
                 np.flip(f), np.expand_dims(f, 0), np.atleast_2d(s), np.broadcast_to(f[0], (2, 3)),
                 np.take_along_axis(f, np.argsort(f, axis=1), axis=1), np.full((2, 2), 1.0), np.zeros_like(f),
                 np.eye(2), np.identity(2), np.diag(f[0]), np.triu(f), np.tril(f), np.kron(spd, spd),
                 np.tensordot(f, f.T, 1), np.vectorize(float)(f), np.apply_along_axis(np.sum, 0, f),
                 np.fromfunction(lambda a, b: a + b, (2, 2)), np.array_equal(f, f), np.r_[f[0], f[1]],
                 np.c_[f[0], f[1]], np.mgrid[0:2, 0:2], np.unravel_index(3, (2, 2)), np.finfo(np.float64).eps,
                 np.iinfo(np.int32).max, np.float32(1.0) + 1, np.errstate(divide="ignore"), np.isnan(f).any(),
                 np.maximum.reduce(f), np.add.accumulate(f[0]), np.multiply.outer(f[0], f[0])],
        # numpy.linalg, numpy.fft, numpy.polynomial
        lambda: [np.linalg.norm(f), np.linalg.norm(f, axis=1), np.linalg.norm(f[0], ord=np.inf),
                 np.linalg.norm(f, ord="fro"), np.linalg.inv(spd), np.linalg.solve(spd, f[:, :2].T), np.linalg.det(spd),
                 np.linalg.eig(spd), np.linalg.eigh(spd), np.linalg.eigvals(spd), np.linalg.svd(f),
                 np.linalg.qr(f), np.linalg.cholesky(spd), np.linalg.lstsq(spd, f[0, :2], rcond=None),
                 np.linalg.pinv(f), np.linalg.matrix_rank(f), np.linalg.slogdet(spd), np.linalg.cond(spd),
                 np.linalg.matrix_power(spd, 3), np.linalg.multi_dot([spd, spd, spd])],
        lambda: [np.fft.fft(f[0]), np.fft.ifft(f[0]), np.fft.rfft(f[0]), np.fft.irfft(f[0]), np.fft.fft2(f),
                 np.fft.fftfreq(4), np.fft.fftshift(f)],
        lambda: [np.polynomial.Polynomial([1.0, 2.0])(0.5), repr(np.polynomial.Polynomial([1.0, 2.0])),
                 np.polynomial.Polynomial.fit(f[0], f[1], 1), np.polynomial.chebyshev.chebval(0.5, [1.0, 2.0]),
                 np.poly1d([1.0, 2.0])(3.0)],
        # numpy.random: Generator, bit generators, the legacy global generator (re-seeded before the program)
        lambda: [rng.normal(size=3), rng.normal(0.0, np.ones(2)), rng.uniform(-1, 1, (2, 2)),
                 rng.uniform(np.zeros(2), np.ones(2)), rng.integers(0, 5, 3), rng.integers(5),
                 rng.choice(5, 3), rng.choice(f.ravel(), 2, replace=False), rng.choice(3, p=[0.2, 0.3, 0.5]),
                 rng.choice(f, 1, axis=0), rng.random(3), rng.standard_normal(2), rng.permutation(3),
                 rng.shuffle(np.arange(3)), rng.multivariate_normal(np.zeros(2), spd), rng.exponential(size=2),
                 rng.beta(1.0, 1.0), rng.gamma(1.0), rng.poisson(1.0), rng.binomial(3, 0.5), rng.dirichlet([1.0, 1.0]),
                 rng.laplace(), rng.triangular(0, 1, 2), rng.lognormal(), rng.vonmises(0.0, 1.0),
                 np.random.default_rng(), np.random.default_rng([1, 2]), np.random.Generator(np.random.PCG64(1)),
                 np.random.SeedSequence(0).spawn(1), np.random.MT19937(0), np.random.Philox(0), np.random.SFC64(0)],
        lambda: [np.random.rand(2), np.random.randn(2), np.random.normal(size=2), np.random.uniform(size=2),
                 np.random.randint(3), np.random.choice(3), np.random.permutation(3), np.random.random(),
                 np.random.RandomState(0).normal()],
    ]
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        for step in steps:
            try:
                step()
            except Exception:  # noqa: BLE001 - the error paths above raise on purpose
                pass


# --------------------------------------------------------------------------------------------------------
# Limits and privileges.
# --------------------------------------------------------------------------------------------------------
def _set_limits(cfg: dict) -> None:
    """CPU, address space, file size, process count and core size limits (inherited by any child)."""
    cpu = max(1, int(math.ceil(cfg["cpu_seconds"])))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
    fsize = cfg["max_output_bytes"] + MB  # room for the .npz container around arrays at the cap
    resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
    resource.setrlimit(resource.RLIMIT_AS, (cfg["memory_bytes"], cfg["memory_bytes"]))
    resource.setrlimit(resource.RLIMIT_NOFILE, (64, 64))
    # No new processes or threads at all (counted per user; root is exempt, hence the uid drop below).
    resource.setrlimit(resource.RLIMIT_NPROC, (0, 0))


def _drop_privileges(cfg: dict) -> None:
    """When started as root, become an unprivileged user (nobody) for the rest of the run."""
    if os.geteuid() != 0:
        return
    uid, gid = int(cfg["drop_uid"]), int(cfg["drop_gid"])
    os.setgroups([])
    os.setgid(gid)
    os.setuid(uid)
    if os.geteuid() == 0 or os.getuid() == 0:
        raise RuntimeError("could not drop root privileges")


# Kernel-level system-call filter (seccomp), x86_64 only: refuses opening any file, creating processes,
# executing programs, sockets, file-system changes and a few dangerous facilities. It cannot be undone by the
# process. Numbers are from the x86_64 syscall table (arch/x86/entry/syscalls/syscall_64.tbl).
_EPERM, _EACCES = 1, 13
_X86_64_DENIED = {
    # open, openat, openat2, creat: no file can be opened (read or write) once the program may run
    2: _EACCES, 257: _EACCES, 437: _EACCES, 85: _EACCES,
    # execve, execveat, fork, vfork, clone, clone3
    59: _EPERM, 322: _EPERM, 57: _EPERM, 58: _EPERM, 56: _EPERM, 435: _EPERM,
    # socket, socketpair, connect, bind, listen, accept, accept4
    41: _EPERM, 53: _EPERM, 42: _EPERM, 49: _EPERM, 50: _EPERM, 43: _EPERM, 288: _EPERM,
    # unlink(at), rename(at, at2), mkdir(at), rmdir, (sym)link(at), chmod family, chown family, truncate, mknod(at)
    87: _EPERM, 263: _EPERM, 82: _EPERM, 264: _EPERM, 316: _EPERM, 83: _EPERM, 258: _EPERM, 84: _EPERM,
    86: _EPERM, 265: _EPERM, 88: _EPERM, 266: _EPERM, 90: _EPERM, 91: _EPERM, 268: _EPERM, 92: _EPERM,
    93: _EPERM, 94: _EPERM, 260: _EPERM, 76: _EPERM, 133: _EPERM, 259: _EPERM,
    # ptrace, process_vm_readv/writev, kill, tkill, tgkill, mount, umount2, pivot_root, chroot, setns, unshare
    101: _EPERM, 310: _EPERM, 311: _EPERM, 62: _EPERM, 200: _EPERM, 234: _EPERM, 165: _EPERM, 166: _EPERM,
    155: _EPERM, 161: _EPERM, 308: _EPERM, 272: _EPERM,
    # io_uring (would bypass this filter), bpf, perf_event_open, keyrings, open_by_handle_at, userfaultfd,
    # modules, kexec, reboot
    425: _EPERM, 426: _EPERM, 427: _EPERM, 321: _EPERM, 298: _EPERM, 250: _EPERM, 248: _EPERM, 249: _EPERM,
    304: _EPERM, 323: _EPERM, 175: _EPERM, 313: _EPERM, 176: _EPERM, 246: _EPERM, 320: _EPERM, 169: _EPERM,
}
_AUDIT_ARCH_X86_64 = 0xC000003E


def _install_seccomp() -> bool:
    """Install the system-call filter; False where it is not supported (not x86_64 Linux).

    Raises OSError when the kernel refuses it on a supported machine (the run then fails closed)."""
    import platform

    if platform.machine() not in ("x86_64", "AMD64") or not sys.platform.startswith("linux"):
        return False
    import ctypes

    class SockFilter(ctypes.Structure):
        _fields_ = [("code", ctypes.c_ushort), ("jt", ctypes.c_ubyte), ("jf", ctypes.c_ubyte),
                    ("k", ctypes.c_uint32)]

    class SockFprog(ctypes.Structure):
        _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.POINTER(SockFilter))]

    ld_abs, jeq, jge, ret = 0x20, 0x15, 0x35, 0x06  # BPF_LD|BPF_W|BPF_ABS, BPF_JMP|BPF_JEQ|BPF_K, ..JGE.., BPF_RET
    kill, allow, errno_ret = 0x80000000, 0x7FFF0000, 0x00050000
    prog = [(ld_abs, 0, 0, 4), (jeq, 1, 0, _AUDIT_ARCH_X86_64), (ret, 0, 0, kill),  # other ABIs: kill
            (ld_abs, 0, 0, 0), (jge, 0, 1, 0x40000000), (ret, 0, 0, errno_ret | _EPERM)]  # x32 ABI: refuse
    for nr, err in _X86_64_DENIED.items():
        prog += [(jeq, 0, 1, nr), (ret, 0, 0, errno_ret | err)]
    prog.append((ret, 0, 0, allow))
    filters = (SockFilter * len(prog))(*[SockFilter(*ins) for ins in prog])
    fprog = SockFprog(len(prog), filters)
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    if libc.prctl(38, 1, 0, 0, 0) != 0:  # PR_SET_NO_NEW_PRIVS
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_NO_NEW_PRIVS) failed")
    if libc.prctl(22, 2, ctypes.addressof(fprog), 0, 0) != 0:  # PR_SET_SECCOMP, SECCOMP_MODE_FILTER
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_SECCOMP) failed")
    return True


# --------------------------------------------------------------------------------------------------------
# Output.
# --------------------------------------------------------------------------------------------------------
def _write_fd(fd: int, data: bytes) -> None:
    """Write all of ``data`` to ``fd`` (no open() needed, so the audit hook is not involved)."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _finish(status_fd: int, status: dict) -> None:
    """Write the status file and leave at once (no finalisers of the program's objects run)."""
    try:
        _write_fd(status_fd, json.dumps(status).encode("utf-8", "replace"))
    finally:
        os._exit(0)


def _format_traceback(exc: BaseException, exc_text: str, code_lines: list, max_chars: int = 4000) -> str:
    """The program's traceback without the runner's own frames, trimmed from the top.

    Only C-level attributes of traceback and frame objects are read here (no program code runs)."""
    entries = []
    tb = exc.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        filename = frame.f_code.co_filename
        if filename != __file__:
            lineno = tb.tb_lineno
            entry = f'  File "{filename}", line {lineno}, in {frame.f_code.co_name}'
            if filename == PROGRAM_FILENAME and 1 <= lineno <= len(code_lines):
                entry += "\n    " + code_lines[lineno - 1].strip()
            entries.append(entry)
        tb = tb.tb_next
    text = "Traceback (most recent call last):\n" + "\n".join(entries[-20:]) + "\n"
    text += exc_text
    if len(text) > max_chars:
        text = "... (trimmed) ...\n" + text[-max_chars:]
    return text


def _convert(result, max_triples: int, max_bytes: int) -> dict:
    """Turn the program's return value into six float64 arrays, or raise :class:`_Finish`."""
    if type(result) is not dict:
        raise _Finish("bad_return", f"heuristic() returned {type(result).__name__}, expected a dict of six arrays")
    keys = list(result.keys())
    if not all(type(k) is str for k in keys):
        raise _Finish("bad_return", "heuristic() returned a dict with non-string keys")
    missing = [k for k in ARRAY_KEYS if k not in result]
    extra = [k for k in keys if k not in ARRAY_KEYS]
    if missing or extra:
        parts = []
        if missing:
            parts.append("missing key(s) " + ", ".join(missing))
        if extra:
            parts.append("unexpected key(s) " + ", ".join(repr(k)[:40] for k in extra[:10]))
        raise _Finish("bad_return", "heuristic() returned a dict with " + "; ".join(parts))
    arrays = {}
    total = 0
    for k in ARRAY_KEYS:
        try:
            a = np.asarray(result[k])
        except Exception as e:  # ragged lists, objects without __array__, ...
            raise _Finish("bad_return", f"{k} is not convertible to a numeric array: {type(e).__name__}: {e}"[:500])
        if type(a) is not np.ndarray or a.dtype.kind not in "biuf":
            raise _Finish("bad_return", f"{k} is not a real numeric array (dtype {a.dtype})")
        total += a.size * 8
        if total > max_bytes:
            raise _Finish("output_too_large", f"the returned arrays exceed {max_bytes // MB} MB (at {k}, shape "
                                              f"{a.shape})")
        arrays[k] = np.array(a, dtype=np.float64, order="C", copy=True)
    n_good = max((int(arrays[k].shape[0]) if arrays[k].ndim else 1) for k in ARRAY_KEYS[:3])
    n_bad = max((int(arrays[k].shape[0]) if arrays[k].ndim else 1) for k in ARRAY_KEYS[3:])
    if n_good + n_bad > max_triples:
        raise _Finish("too_many_triples", f"the program returned {n_good} good + {n_bad} bad triples, more than "
                                          f"the limit of {max_triples}")
    return arrays


def _returned_keys(result) -> list | None:
    """The string keys of a returned dict (for the contract's template check), else None."""
    if type(result) is not dict:
        return None
    return sorted(k[:60] for k in result if type(k) is str)[:20]


def _constants(ns: dict) -> dict:
    """TASK / OBS_DIM / ACT_DIM as the program defined them (plain str/int values only)."""
    out = {}
    for name in ("TASK", "OBS_DIM", "ACT_DIM"):
        v = ns.get(name)
        if type(v) is str:
            out[name] = v[:200]
        elif type(v) is int and abs(v) < 10**9:
            out[name] = v
    return out


def main(workdir: str) -> None:
    """Run the program found in ``workdir`` and report through status.json / result.npz."""
    with open(os.path.join(workdir, "config.json"), encoding="utf-8") as fh:
        cfg = json.load(fh)
    with open(os.path.join(workdir, "program.py"), encoding="utf-8") as fh:
        code = fh.read()
    states = np.load(os.path.join(workdir, "states.npy"), allow_pickle=False)
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0)
    status_fd = os.open(os.path.join(workdir, "status.json"), flags, 0o600)
    result_fd = os.open(os.path.join(workdir, "result.npz"), flags, 0o600)
    guards = bool(cfg["runtime_guards"])
    code_lines = code.splitlines()

    try:
        _warm_up_numpy()
        program_builtins = (_build_guarded_builtins(frozenset(cfg["allowed_modules"]),
                                                    frozenset(cfg["forbidden_attributes"]),
                                                    list(cfg["forbidden_builtins"]))
                            if guards else builtins.__dict__)
        seed = int(cfg["seed"])
        rng = np.random.default_rng(seed)
        random.seed(seed)
        np.random.seed(seed % 2**32)
        reserve = bytearray(16 * MB)  # released on MemoryError so that the report can still be written
        _set_limits(cfg)
        _drop_privileges(cfg)
        seccomp = _install_seccomp() if cfg.get("seccomp", True) else False
    except Exception as e:
        _finish(status_fd, {"ok": False, "reason": "internal_error",
                            "message": f"sandbox setup failed: {type(e).__name__}: {e}"})

    isolation = {"uid": os.getuid(), "seccomp": seccomp}
    for name in [m for m in sys.modules if m == "ctypes" or m.startswith("ctypes.") or m == "_ctypes"]:
        sys.modules.pop(name, None)
    if guards:
        sys.addaudithook(_audit_hook)
        warnings.showwarning = _show_warning
        sys.stdout = _CappedStream(sys.stdout, cfg["max_output_bytes"])
        sys.stderr = _CappedStream(sys.stderr, cfg["max_output_bytes"])

    ns = {"__builtins__": program_builtins, "__name__": "heuristic_program", "__doc__": None}
    failure = None
    exc_holder = exc_text = None
    arrays = returned = None
    _STATE["phase"] = "program"
    try:
        try:
            compiled = compile(code, PROGRAM_FILENAME, "exec", dont_inherit=True)
        except (SyntaxError, ValueError) as e:
            raise _Finish("syntax_error", f"{type(e).__name__}: {e}")
        exec(compiled, ns)
        fn = ns.get("heuristic")
        if not callable(fn):
            raise _Finish("missing_function", "the program defines no function heuristic(states, rng) at module "
                                              "level")
        result = fn(states.copy(), rng)
        returned = _returned_keys(result)
        arrays = _convert(result, int(cfg["max_triples"]), int(cfg["max_output_bytes"]))
        del result, fn
    except _Finish as f:
        failure = (f.reason, f.message)
    except MemoryError:
        del reserve
        failure = ("memory_limit", f"the program exceeded the memory limit of {cfg['memory_bytes'] // MB} MB "
                                   "(MemoryError)")
    except BaseException as e:  # noqa: BLE001 - anything the program raises, SystemExit included
        exc_holder = e
        try:  # str() of a program-defined exception runs program code: do it while the guards are strict
            exc_text = "".join(traceback.format_exception_only(type(e), e)).rstrip()[-2000:]
        except BaseException:  # noqa: BLE001
            exc_text = f"{type(e).__name__}: <unprintable exception>"
    constants = _constants(ns)
    ns.clear()
    gc.collect()
    _STATE["phase"] = "report"

    violation = _STATE["violation"]
    if violation is not None:
        message = violation[1]
        if exc_holder is not None and not isinstance(exc_holder, (SandboxViolation, SandboxImportError,
                                                                  OutputTooLarge)):
            message += " (the program caught the refusal and went on; it then raised " \
                       f"{type(exc_holder).__name__})"
        _finish(status_fd, {"ok": False, "reason": violation[0], "message": message, "constants": constants})
    if exc_holder is not None:
        if isinstance(exc_holder, OSError) and exc_holder.errno == errno.EFBIG:
            failure = ("output_too_large", f"output file size limit reached: {exc_holder}")
        elif isinstance(exc_holder, OSError) and exc_holder.errno in (errno.EAGAIN, errno.EPERM, errno.EACCES):
            failure = ("runtime_error", "the operating system refused an operation (the sandbox allows no files, "
                                        "processes or sockets):\n" + _format_traceback(exc_holder, exc_text,
                                                                                       code_lines))
        else:
            failure = ("runtime_error", _format_traceback(exc_holder, exc_text, code_lines))
        exc_holder = None
    if failure is not None:
        _finish(status_fd, {"ok": False, "reason": failure[0], "message": failure[1], "constants": constants,
                            "returned_keys": returned})

    buf = io.BytesIO()
    try:
        np.savez(buf, **arrays)
        _write_fd(result_fd, buf.getvalue())
    except OSError as e:
        _finish(status_fd, {"ok": False, "reason": "output_too_large",
                            "message": f"could not write the returned arrays: {e}", "constants": constants})
    _finish(status_fd, {"ok": True, "constants": constants, "returned_keys": returned, "isolation": isolation})


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.stderr.write("usage: _sandbox_child.py WORKDIR\n")
        os._exit(2)
    try:
        main(sys.argv[1])
    except BaseException as e:  # noqa: BLE001 - report anything rather than die silently
        sys.stderr.write(f"sandbox child failed: {type(e).__name__}: {e}\n")
        os._exit(3)
