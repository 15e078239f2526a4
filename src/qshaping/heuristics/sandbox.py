"""Run an untrusted heuristic program in a separate, limited process and get its six arrays back.

A heuristic program (see ``docs/heuristic-template.md``) is LLM-written or hand-written Python. It never runs
inside the calling process. :func:`run_program` checks it statically, then runs it in a fresh
``python -I -B`` child (``_sandbox_child.py``) in a new temporary working directory with a minimal
environment, and reads back only a status JSON and an uncompressed ``.npz`` of float64 arrays, loaded with
``allow_pickle=False`` and validated again here.

Layers of protection, outermost first:

1. **Process isolation and OS limits** (always on): a separate process in its own session (the whole
   process group is killed on the wall-clock timeout); ``RLIMIT_CPU`` (SIGXCPU, then SIGKILL one second
   later), ``RLIMIT_AS`` (address space), ``RLIMIT_FSIZE`` (largest file it may write, also caps its
   stdout/stderr, which go to files), ``RLIMIT_NPROC = 0`` (no fork, no threads), ``RLIMIT_NOFILE``,
   ``RLIMIT_CORE = 0``; when started as root the child switches to the unprivileged user *nobody* after its
   imports (root ignores ``RLIMIT_NPROC`` and may write anywhere); on x86_64 Linux a **seccomp** filter
   installed before the program runs makes the kernel refuse opening any file (read or write), execve,
   fork/clone, sockets, file-system changes (unlink, rename, mkdir, chmod, ...), ptrace, kill, mount,
   namespaces, io_uring, bpf and module loading, and kills the process on a foreign syscall ABI;
   ``setpriv --no-new-privs`` (no privilege gain through set-uid programs) and ``unshare --net`` (an empty
   network namespace: no interface but a down loopback) when those tools work here; a fresh temporary
   working directory, removed afterwards; environment reduced to PATH, HOME, TMPDIR, locale and
   single-thread settings (``OMP_NUM_THREADS=1``, ``OMP_WAIT_POLICY=PASSIVE``).
2. **Run-time guards in the child** (defence in depth): restricted builtins (no ``open``, ``eval``,
   ``exec``, ``getattr``, ... - calling one reports ``forbidden_name``), an import function that only hands
   out proxies of the allowed modules, and an audit hook (:func:`sys.addaudithook`) that refuses opening
   files, sockets, subprocesses, ``os.*`` operations, ``ctypes``, new imports and frame introspection while
   the program runs. A proxy holds everything its module defines (its ``__dict__``: ``np.abs``,
   ``np.min``, ``np.round``, ``np.pi``, ``np.newaxis``, ``np.float32``, ...) except names starting with
   ``_``, other modules and the deny-list :data:`FORBIDDEN_ATTRIBUTES` (file I/O, ``ctypes``,
   ``memmap``, ``lib``, ``core``, ...). Everything the program may import is imported before it runs, and
   numpy's lazily imported helpers (``numpy.core._methods`` behind ``ndarray.min/max/sum/mean/std/...``,
   ``numpy.core._exceptions``, ...) are imported and each common array method, printing, error path,
   ``linalg``, ``fft`` and ``random`` call is run once beforehand, so that numpy has cached them.
3. **Static check** (:func:`check_static`, before anything runs): the program must parse, import only
   allowed modules and use no forbidden builtin, dunder name, attribute starting with ``_`` or I/O /
   introspection attribute (``load``, ``tofile``, ``lib``, ``gi_frame``, ...).

This is not a jail. Layers 2 and 3 are Python-level and can have holes (a new trick, a bug in numpy that
corrupts memory); what bounds the damage then is layer 1: resources are capped and, with the seccomp
filter, the kernel refuses files, processes and sockets whatever the program does. The filter is a deny-list
(a syscall it does not name is allowed), and it is x86_64 only: elsewhere, without root (no uid drop) and
without ``unshare``, a program that got past layers 2 and 3 could read and write what the calling user can
and use the network. The kernel itself is shared (a kernel exploit escapes everything). Run untrusted
programs on a machine (or container) you can afford to lose.

Reason codes of :class:`SandboxError` are listed in :data:`REASONS`.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import math
import os
import platform
import pwd
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from qshaping.heuristics.heuristic_set import ARRAY_KEYS, HeuristicSet, HeuristicSetError

__all__ = [
    "ALLOWED_MODULES", "REASONS", "SandboxError", "SandboxLimits", "Violation", "check_static", "isolation_info",
    "run_heuristic", "run_program", "static_violations",
]

#: Every reason code a :class:`SandboxError` can carry, with its meaning.
REASONS: dict[str, str] = {
    "code_too_large": "the program text is longer than MAX_CODE_CHARS",
    "syntax_error": "the program does not parse or compile",
    "forbidden_import": "the program imports a module outside the allow-list (static check, or refused at run time)",
    "forbidden_name": "the program uses a forbidden builtin, dunder name or attribute (static check), or called "
                      "a forbidden builtin at run time",
    "forbidden_operation": "at run time the program attempted a refused operation (file, network, process, "
                           "import or frame access) and the audit hook stopped it",
    "missing_function": "after running the module there is no callable heuristic at module level",
    "runtime_error": "the program raised an exception (the message has its trimmed traceback)",
    "timeout": "the wall-clock limit was exceeded; the whole process group was killed",
    "cpu_limit": "the CPU-time limit was exceeded (SIGXCPU / SIGKILL from RLIMIT_CPU)",
    "memory_limit": "the address-space limit was hit (MemoryError)",
    "output_too_large": "the program printed, or returned arrays, larger than max_output_mb",
    "too_many_triples": "more than max_triples good + bad triples were returned",
    "bad_return": "heuristic() did not return a dict with exactly the six keys of real numeric arrays",
    "non_finite": "a returned array contains NaN or inf (run_program with reject_non_finite=True)",
    "invalid_set": "run_heuristic only: the arrays do not form a valid HeuristicSet for the task "
                   "(shapes, action bounds, Q signs)",
    "crashed": "the child process died abnormally (a signal such as SIGSEGV, or exit without a report)",
    "internal_error": "the sandbox itself failed (could not start the child, unreadable report)",
}

#: Modules (and submodules) a program may import.
ALLOWED_MODULES: frozenset[str] = frozenset({
    "numpy", "numpy.linalg", "numpy.random", "numpy.fft", "numpy.emath", "numpy.dtypes", "numpy.exceptions",
    "numpy.polynomial", "numpy.polynomial.polynomial", "numpy.polynomial.chebyshev",
    "numpy.polynomial.legendre", "numpy.polynomial.hermite", "numpy.polynomial.hermite_e",
    "numpy.polynomial.laguerre",
    "math", "random", "itertools", "functools", "collections", "collections.abc", "dataclasses", "typing",
})

#: Builtins a program may not name (the child replaces them with stubs that refuse).
FORBIDDEN_BUILTINS: frozenset[str] = frozenset({
    "__import__", "eval", "exec", "compile", "open", "input", "breakpoint", "getattr", "setattr", "delattr",
    "globals", "locals", "vars", "dir", "help", "exit", "quit", "memoryview", "__build_class__",
    "__builtins__", "__loader__", "__spec__",
})

#: Attribute (and from-import) names a program may not use, whatever the object.
FORBIDDEN_ATTRIBUTES: frozenset[str] = frozenset({
    # numpy file I/O, pickling and raw memory
    "load", "loads", "save", "savez", "savez_compressed", "savetxt", "loadtxt", "genfromtxt", "fromfile",
    "fromregex", "tofile", "dump", "dumps", "memmap", "DataSource", "recfromcsv", "recfromtxt", "ctypes",
    "cffi", "ctypeslib", "from_dlpack", "byte_bounds",
    # numpy submodules and helpers that reach the file system, compilers or other modules
    "lib", "core", "distutils", "f2py", "testing", "compat", "ma", "rec", "char", "matlib", "os", "sys",
    "info", "source", "lookfor", "who", "show_config", "show_runtime", "get_include", "test", "add_newdoc",
    "set_string_function", "safe_eval", "deprecate",
    # replaces ndarray arithmetic for the whole process (the runner's own code included) with program callables
    "set_numeric_ops",
    # typing helpers that evaluate strings
    "get_type_hints", "ForwardRef",
    # frames, code and generator internals (they lead to the real builtins)
    "gi_frame", "gi_code", "gi_yieldfrom", "cr_frame", "cr_code", "cr_await", "ag_frame", "ag_code",
    "ag_await", "f_back", "f_globals", "f_locals", "f_builtins", "f_code", "f_trace", "tb_frame", "tb_next",
    "co_code", "co_consts", "co_names", "mro",
    # process and file access, in case a module object leaks through
    "system", "popen", "fork", "spawn", "execv", "execve", "remove", "unlink", "rmdir", "rmtree", "chmod",
})

#: Dunder attributes that are harmless and common (``super().__init__()``).
ALLOWED_DUNDER_ATTRIBUTES: frozenset[str] = frozenset({"__init__", "__name__", "__qualname__", "__doc__"})
#: Dunder names (identifiers) a program may use.
ALLOWED_DUNDER_NAMES: frozenset[str] = frozenset({"__name__"})
#: Longest program text accepted.
MAX_CODE_CHARS = 200_000

_CHILD_SCRIPT = Path(__file__).with_name("_sandbox_child.py")
_MB = 1024 * 1024
_STDERR_TAIL = 3000


@dataclass(frozen=True)
class SandboxLimits:
    """Resource limits for one sandboxed run.

    Attributes:
        wall_seconds: wall-clock limit for the whole child (start-up, about 0.3 s, included).
        cpu_seconds: CPU-time limit (``RLIMIT_CPU``; rounded up to whole seconds).
        memory_mb: address-space limit of the child (``RLIMIT_AS``); the interpreter with numpy already
            uses about 100-150 MB of it.
        max_output_mb: cap on what the program prints (each of stdout/stderr) and on the returned arrays.
        max_triples: cap on good + bad triples returned.
    """

    wall_seconds: float = 20.0
    cpu_seconds: float = 20.0
    memory_mb: int = 1024
    max_output_mb: int = 64
    max_triples: int = 100_000

    def __post_init__(self) -> None:
        for name in ("wall_seconds", "cpu_seconds", "memory_mb", "max_output_mb", "max_triples"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"SandboxLimits.{name} must be a positive number, got {value!r}")
        if self.memory_mb < 200:
            raise ValueError("SandboxLimits.memory_mb must be at least 200 (the interpreter needs ~150 MB)")


class SandboxError(RuntimeError):
    """A program that could not be run to a valid result. ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, message: str):
        super().__init__(reason, message)
        if reason not in REASONS:
            raise ValueError(f"unknown sandbox reason {reason!r}")
        self.reason = reason
        self.message = message

    def __str__(self) -> str:
        return f"{self.reason}: {self.message}"


# ----------------------------------------------------------------------------------------------------------
# Static check
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Violation:
    """One static finding: its reason code, line and a message."""

    reason: str
    lineno: int
    message: str


def _module_allowed(name: str) -> bool:
    return name in ALLOWED_MODULES


def _attribute_problem(attr: str) -> Optional[str]:
    if attr.startswith("_") and attr not in ALLOWED_DUNDER_ATTRIBUTES:
        return f"attribute {attr!r} (attributes starting with '_' are not allowed)"
    if attr in FORBIDDEN_ATTRIBUTES:
        return f"attribute {attr!r} (file, process or introspection access is not allowed)"
    return None


class _StaticChecker(ast.NodeVisitor):
    """Collects :class:`Violation` objects for imports, names and attributes."""

    def __init__(self) -> None:
        self.violations: list[Violation] = []

    def _add(self, reason: str, node: ast.AST, message: str) -> None:
        self.violations.append(Violation(reason, getattr(node, "lineno", 0), message))

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if not _module_allowed(alias.name):
                self._add("forbidden_import", node, f"import of {alias.name!r} (allowed: numpy, math, random, "
                                                    "itertools, functools, collections, dataclasses, typing)")
        self.generic_visit(node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        module = node.module or ""
        if node.level:
            self._add("forbidden_import", node, "relative import (only absolute imports of allowed modules)")
        elif not _module_allowed(module):
            self._add("forbidden_import", node, f"import from {module!r} (allowed: numpy, math, random, "
                                                "itertools, functools, collections, dataclasses, typing)")
        for alias in node.names:
            if alias.name == "*":
                self._add("forbidden_import", node, f"'from {module} import *' (import names explicitly)")
                continue
            if f"{module}.{alias.name}" in ALLOWED_MODULES:
                continue
            problem = _attribute_problem(alias.name)
            if problem:
                self._add("forbidden_import", node, f"'from {module} import {alias.name}': {problem}")
        self.generic_visit(node)

    def visit_Name(self, node: ast.Name) -> None:
        name = node.id
        if name in FORBIDDEN_BUILTINS:
            self._add("forbidden_name", node, f"name {name!r} (not available in the sandbox)")
        elif name.startswith("__") and name not in ALLOWED_DUNDER_NAMES:
            self._add("forbidden_name", node, f"name {name!r} (dunder names are not allowed)")
        self.generic_visit(node)

    def visit_Attribute(self, node: ast.Attribute) -> None:
        problem = _attribute_problem(node.attr)
        if problem:
            self._add("forbidden_name", node, problem)
        self.generic_visit(node)

    def visit_MatchClass(self, node: ast.AST) -> None:  # ``case C(__class__=x)`` reads attributes too
        for attr in getattr(node, "kwd_attrs", []):
            problem = _attribute_problem(attr)
            if problem:
                self._add("forbidden_name", node, f"match pattern on {problem}")
        self.generic_visit(node)

    def _check_def_name(self, node: ast.AST, name: str) -> None:
        if name in FORBIDDEN_BUILTINS:
            self._add("forbidden_name", node, f"definition of {name!r} (shadows a forbidden builtin)")

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
        self._check_def_name(node, node.name)
        self.generic_visit(node)

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_Global(self, node: ast.Global) -> None:
        for name in node.names:
            if name.startswith("__"):
                self._add("forbidden_name", node, f"global declaration of {name!r}")
        self.generic_visit(node)


def _parse(code: str) -> ast.Module:
    """Parse ``code`` or raise ``SandboxError('syntax_error' | 'code_too_large')``."""
    if not isinstance(code, str):
        raise TypeError(f"code must be a str, got {type(code).__name__}")
    if len(code) > MAX_CODE_CHARS:
        raise SandboxError("code_too_large", f"the program has {len(code)} characters, more than {MAX_CODE_CHARS}")
    try:
        return ast.parse(code, filename="<heuristic>")
    except SyntaxError as e:
        where = f"line {e.lineno}" + (f", column {e.offset}" if e.offset else "")
        text = f": {e.text.strip()}" if e.text else ""
        raise SandboxError("syntax_error", f"{e.msg} ({where}){text}") from None
    except (ValueError, RecursionError, MemoryError) as e:  # NUL bytes, absurd nesting
        raise SandboxError("syntax_error", f"{type(e).__name__}: {e}") from None


def static_violations(code: str) -> list[Violation]:
    """All static findings (imports, names, attributes) in source order; raises on unparsable code.

    Raises:
        SandboxError: ``syntax_error`` or ``code_too_large`` when the program cannot be analysed.
    """
    tree = _parse(code)
    checker = _StaticChecker()
    try:
        checker.visit(tree)
    except RecursionError:
        raise SandboxError("syntax_error", "the program is nested too deeply to be analysed") from None
    return sorted(checker.violations, key=lambda v: v.lineno)


def check_static(code: str) -> None:
    """Raise :class:`SandboxError` for the first static finding (with up to nine more in the message)."""
    found = static_violations(code)
    if not found:
        return
    first = found[0]
    lines = [f"line {v.lineno}: {v.message}" for v in found[:10]]
    if len(found) > 10:
        lines.append(f"... and {len(found) - 10} more")
    label = "forbidden import" if first.reason == "forbidden_import" else "forbidden name"
    raise SandboxError(first.reason, f"{label}: " + "; ".join(lines))


# ----------------------------------------------------------------------------------------------------------
# Isolation tools available here
# ----------------------------------------------------------------------------------------------------------
def _works(cmd: list[str]) -> bool:
    try:
        return subprocess.run(cmd + ["true"], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, timeout=10, env={"PATH": "/usr/bin:/bin"}).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


@functools.lru_cache(maxsize=1)
def _wrapper_prefix() -> tuple[str, ...]:
    """``setpriv --no-new-privs`` and ``unshare --net`` (or its user-namespace variant), where they work."""
    prefix: list[str] = []
    setpriv = shutil.which("setpriv", path="/usr/bin:/bin:/usr/sbin:/sbin")
    if setpriv and _works([setpriv, "--no-new-privs"]):
        prefix.append(setpriv)
        prefix.append("--no-new-privs")
    unshare = shutil.which("unshare", path="/usr/bin:/bin:/usr/sbin:/sbin")
    if unshare:
        for variant in ([unshare, "--net"], [unshare, "--net", "--map-current-user"]):
            if _works(variant):
                prefix += variant
                break
    return tuple(prefix)


def isolation_info() -> dict[str, bool]:
    """Which OS-level isolation the child gets here: network namespace, no_new_privs, seccomp filter, uid drop.

    ``seccomp`` says whether the filter is supported on this architecture (x86_64 Linux); the child installs
    it after dropping privileges and reports a failure to do so as ``internal_error``."""
    prefix = _wrapper_prefix()
    return {"network_namespace": any(p.endswith("unshare") for p in prefix),
            "no_new_privs": "--no-new-privs" in prefix,
            "seccomp": sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64"),
            "drops_root": os.geteuid() == 0}


def _nobody() -> tuple[int, int]:
    try:
        entry = pwd.getpwnam("nobody")
        return entry.pw_uid, entry.pw_gid
    except KeyError:
        return 65534, 65534


def _child_env(workdir: str) -> dict[str, str]:
    return {
        "PATH": "/usr/bin:/bin", "HOME": workdir, "TMPDIR": workdir, "LANG": "C.UTF-8", "LC_ALL": "C.UTF-8",
        "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
        "NUMEXPR_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE",
    }


# ----------------------------------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------------------------------
@dataclass
class _Outcome:
    """What one sandboxed run produced (``error`` is None on success)."""

    arrays: Optional[dict[str, np.ndarray]] = None
    error: Optional[SandboxError] = None
    constants: dict[str, Any] = field(default_factory=dict)
    returned_keys: Optional[list[str]] = None
    wall_seconds: float = 0.0
    cpu_seconds: float = 0.0


def _read_capped(path: Path, limit: int, tail: bool = False) -> bytes:
    try:
        with open(path, "rb") as fh:
            if tail:
                size = fh.seek(0, os.SEEK_END)
                fh.seek(max(0, size - limit))
            return fh.read(limit)
    except OSError:
        return b""


def _load_result(path: Path, limits: SandboxLimits) -> dict[str, np.ndarray]:
    """Load and re-validate the child's ``result.npz`` (the child is not trusted either)."""
    cap = limits.max_output_mb * _MB
    try:
        size = path.stat().st_size
    except OSError:
        raise SandboxError("crashed", "the program reported success but wrote no result file") from None
    if size > cap + _MB:
        raise SandboxError("output_too_large", f"the result file has {size} bytes, over {limits.max_output_mb} MB")
    expected = {f"{k}.npy" for k in ARRAY_KEYS}
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            names = {i.filename for i in infos}
            if names != expected or len(infos) != len(expected):
                raise SandboxError("internal_error", f"unexpected members in the result file: {sorted(names)[:10]}")
            if any(i.compress_type != zipfile.ZIP_STORED or i.file_size > cap + 4096 for i in infos):
                raise SandboxError("output_too_large", "the result file has compressed or oversized members")
        out: dict[str, np.ndarray] = {}
        with np.load(path, allow_pickle=False) as z:
            for k in ARRAY_KEYS:
                a = z[k]
                if a.dtype != np.float64:
                    raise SandboxError("internal_error", f"{k} came back with dtype {a.dtype}")
                out[k] = a
    except SandboxError:
        raise
    except Exception as e:  # noqa: BLE001 - a malformed file from a misbehaving child
        raise SandboxError("internal_error", f"unreadable result file: {type(e).__name__}: {e}") from None
    if sum(a.nbytes for a in out.values()) > cap:
        raise SandboxError("output_too_large", f"the returned arrays exceed {limits.max_output_mb} MB")
    n = sum(int(out[k].shape[0]) if out[k].ndim else 1 for k in ("good_q", "bad_q"))
    if n > limits.max_triples:
        raise SandboxError("too_many_triples", f"{n} triples returned, more than the limit of {limits.max_triples}")
    return out


def _describe_signal(sig: int) -> str:
    try:
        return signal.Signals(sig).name
    except ValueError:
        return f"signal {sig}"


def _classify_death(rc: int, killed_by_us: bool, cpu: float, limits: SandboxLimits, stderr_tail: str) -> SandboxError:
    """Name the cause when the child left no valid status report."""
    if killed_by_us:
        return SandboxError("timeout", f"the program exceeded the wall-clock limit of {limits.wall_seconds:g} s "
                                       "and was killed")
    tail = f"; stderr: {stderr_tail}" if stderr_tail else ""
    if rc < 0:
        sig = -rc
        if sig == signal.SIGXCPU or (sig == signal.SIGKILL and cpu >= math.ceil(limits.cpu_seconds) - 0.05):
            return SandboxError("cpu_limit", f"the program exceeded the CPU-time limit of {limits.cpu_seconds:g} s "
                                             f"(killed by {_describe_signal(sig)} after {cpu:.1f} s of CPU)")
        if sig == signal.SIGXFSZ:
            return SandboxError("output_too_large", f"the program wrote more than {limits.max_output_mb} MB")
        return SandboxError("crashed", f"the program process was killed by {_describe_signal(sig)}{tail}")
    return SandboxError("crashed", f"the program process exited with status {rc} without a report{tail}")


def _validate_states(states: np.ndarray) -> np.ndarray:
    arr = np.asarray(states, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"states must be a 2-D array (N, obs_dim), got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def _execute(code: str, states: np.ndarray, seed: int, limits: SandboxLimits, *, reject_non_finite: bool,
             skip_static_check: bool = False, skip_runtime_guards: bool = False,
             skip_seccomp: bool = False) -> _Outcome:
    """Run the program and return everything it produced; never raises SandboxError (it is in ``error``)."""
    states = _validate_states(states)
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    try:
        if skip_static_check:
            _parse(code)
        else:
            check_static(code)
    except SandboxError as e:
        return _Outcome(error=e)

    workdir = Path(tempfile.mkdtemp(prefix="qshaping-sandbox-"))
    started = time.monotonic()
    try:
        uid, gid = _nobody()
        config = {
            "seed": seed, "cpu_seconds": float(limits.cpu_seconds), "memory_bytes": int(limits.memory_mb) * _MB,
            "max_output_bytes": int(limits.max_output_mb) * _MB, "max_triples": int(limits.max_triples),
            "runtime_guards": not skip_runtime_guards, "seccomp": not skip_seccomp, "drop_uid": uid, "drop_gid": gid,
            "allowed_modules": sorted(ALLOWED_MODULES), "forbidden_attributes": sorted(FORBIDDEN_ATTRIBUTES),
            "forbidden_builtins": sorted(FORBIDDEN_BUILTINS),
        }
        (workdir / "config.json").write_text(json.dumps(config), encoding="utf-8")
        (workdir / "program.py").write_text(code, encoding="utf-8")
        np.save(workdir / "states.npy", states, allow_pickle=False)
        cmd = [*_wrapper_prefix(), sys.executable, "-I", "-B", str(_CHILD_SCRIPT), str(workdir)]
        with open(workdir / "stdout.txt", "wb") as out_fh, open(workdir / "stderr.txt", "wb") as err_fh:
            try:
                proc = subprocess.Popen(cmd, cwd=workdir, env=_child_env(str(workdir)), stdin=subprocess.DEVNULL,
                                        stdout=out_fh, stderr=err_fh, close_fds=True, start_new_session=True)
            except OSError as e:
                return _Outcome(error=SandboxError("internal_error", f"could not start the sandbox child: {e}"))
        rc, killed_by_us, cpu = _wait(proc, limits.wall_seconds)
        wall = time.monotonic() - started
        stderr_tail = _read_capped(workdir / "stderr.txt", _STDERR_TAIL, tail=True).decode("utf-8", "replace")
        status = _read_status(workdir / "status.json")
        constants = status.get("constants") if isinstance(status, dict) else None
        constants = {k: v for k, v in (constants or {}).items()
                     if k in ("TASK", "OBS_DIM", "ACT_DIM") and type(v) in (str, int)}
        keys = status.get("returned_keys") if isinstance(status, dict) else None
        keys = [str(k)[:60] for k in keys][:20] if isinstance(keys, list) else None
        outcome = _Outcome(constants=constants, returned_keys=keys, wall_seconds=wall, cpu_seconds=cpu)
        if killed_by_us or not isinstance(status, dict):
            outcome.error = _classify_death(rc, killed_by_us, cpu, limits, stderr_tail.strip()[-1000:])
            return outcome
        if not status.get("ok"):
            reason = status.get("reason")
            message = str(status.get("message", ""))[:6000]
            if reason not in REASONS or reason in ("invalid_set", "non_finite"):
                reason, message = "internal_error", f"unexpected report from the child: {str(reason)[:50]}"
            outcome.error = SandboxError(reason, message)
            return outcome
        try:
            arrays = _load_result(workdir / "result.npz", limits)
        except SandboxError as e:
            outcome.error = e
            return outcome
        if reject_non_finite:
            bad = [k for k in ARRAY_KEYS if not np.all(np.isfinite(arrays[k]))]
            if bad:
                outcome.error = SandboxError("non_finite", f"NaN or inf in {', '.join(bad)}")
                return outcome
        outcome.arrays = arrays
        return outcome
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def _read_status(path: Path) -> Optional[dict]:
    raw = _read_capped(path, 1_000_000)
    if not raw:
        return None
    try:
        status = json.loads(raw.decode("utf-8", "replace"))
    except ValueError:
        return None
    return status if isinstance(status, dict) else None


def _wait(proc: subprocess.Popen, wall_seconds: float) -> tuple[int, bool, float]:
    """Wait for the child with a wall-clock deadline; kill its process group; return (rc, killed, cpu)."""
    deadline = time.monotonic() + wall_seconds
    killed = False
    delay = 0.002
    try:
        while True:
            try:
                info = os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
            except ChildProcessError:
                info = True
            if info is not None:
                break
            if time.monotonic() >= deadline:
                _killpg(proc.pid)
                killed = True
                break
            time.sleep(delay)
            delay = min(delay * 1.5, 0.05)
    except BaseException:  # KeyboardInterrupt in the parent: do not leave the child running
        _killpg(proc.pid)
        proc.wait()
        raise
    # The leader has exited (or was just killed) but is not reaped yet, so its group id cannot be reused:
    # kill anything left in the group, then reap.
    _killpg(proc.pid)
    try:
        _, status, usage = os.wait4(proc.pid, 0)
        rc = os.waitstatus_to_exitcode(status)
        cpu = usage.ru_utime + usage.ru_stime
    except ChildProcessError:
        rc, cpu = proc.wait(), 0.0
    proc.returncode = rc
    return rc, killed, cpu


def _killpg(pgid: int) -> None:
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def run_program(code: str, states: np.ndarray, seed: int, limits: SandboxLimits = SandboxLimits(), *,
                reject_non_finite: bool = True, _skip_static_check: bool = False,
                _skip_runtime_guards: bool = False, _skip_seccomp: bool = False) -> dict[str, np.ndarray]:
    """Run a heuristic program in the sandbox and return its six raw arrays (float64).

    Args:
        code: the program text (see ``docs/heuristic-template.md``).
        states: (N, obs_dim) visited states handed to ``heuristic(states, rng)``.
        seed: seeds the ``rng`` argument (``np.random.default_rng(seed)``) and the ``random`` / legacy numpy
            global generators in the child.
        limits: resource limits.
        reject_non_finite: raise ``non_finite`` when an array holds NaN or inf (the contract checker turns it
            off to judge the values itself).
        _skip_static_check, _skip_runtime_guards, _skip_seccomp: TESTS ONLY - switch off the static check,
            the run-time guards and the system-call filter, to prove that the remaining layers still hold.
            Never use them for real programs.

    Returns:
        The dict of the six arrays (any shapes; nothing task-specific is checked here).

    Raises:
        SandboxError: with one of the :data:`REASONS` codes. The calling process is never at risk.
        ValueError: ``states`` is not 2-D (a caller error).
    """
    outcome = _execute(code, states, seed, limits, reject_non_finite=reject_non_finite,
                       skip_static_check=_skip_static_check, skip_runtime_guards=_skip_runtime_guards,
                       skip_seccomp=_skip_seccomp)
    if outcome.error is not None:
        raise outcome.error
    assert outcome.arrays is not None
    return outcome.arrays


def run_heuristic(code: str, task: Any, states: np.ndarray, seed: int,
                  limits: SandboxLimits = SandboxLimits()) -> HeuristicSet:
    """Run a program in the sandbox and validate its arrays for ``task`` into a :class:`HeuristicSet`.

    :class:`~qshaping.heuristics.heuristic_set.HeuristicSetError` (wrong shapes, actions out of bounds,
    wrong Q signs, no good triple) is re-raised as ``SandboxError("invalid_set", ...)``. The |Q| <= 10 *
    q_scale rule is the contract checker's (:func:`qshaping.heuristics.contract.check_program`), not this
    function's.
    """
    from qshaping.heuristics.template import TEMPLATE_VERSION

    arrays = run_program(code, states, seed, limits)
    low, high = task.action_bounds()
    provenance = {"kind": "heuristic_program", "task": task.id, "seed": int(seed),
                  "code_sha256": hashlib.sha256(code.encode("utf-8")).hexdigest(),
                  "template_version": TEMPLATE_VERSION, "n_states": int(np.asarray(states).shape[0])}
    try:
        return HeuristicSet.from_arrays(arrays, task.obs_dim, task.act_dim, low, high, provenance=provenance)
    except HeuristicSetError as e:
        raise SandboxError("invalid_set", str(e)) from e
