"""The heuristic sandbox: every hostile program is stopped with the right reason and changes nothing outside.

Each hostile case runs with all protection layers first (the static check refuses it); some run again with
the private test-only switches ``_skip_static_check`` / ``_skip_runtime_guards`` to show that the run-time
guards, and then the OS-level limits, still hold on their own.
"""

from __future__ import annotations

import os
import random
import socket
import tempfile
import textwrap
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from conftest import pendulum_task

from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.heuristics.sandbox import (
    REASONS, SandboxError, SandboxLimits, check_static, isolation_info, run_heuristic, run_program,
)

FAST = SandboxLimits(wall_seconds=8, cpu_seconds=4, memory_mb=400, max_output_mb=1, max_triples=1000)
HEADER = 'import numpy as np\nTASK = "Pendulum-v1"\nOBS_DIM = 3\nACT_DIM = 1\n\n'
GOOD_RETURN = """
    n = states.shape[0]
    return dict(good_states=states, good_actions=np.zeros((n, 1)), good_q=np.ones(n),
                bad_states=states, bad_actions=np.full((n, 1), 2.0), bad_q=-np.ones(n))
"""
STATES = np.random.default_rng(0).normal(size=(8, 3))
ROOT = os.geteuid() == 0
SECCOMP = isolation_info()["seccomp"]
NO_GUARDS = dict(_skip_static_check=True, _skip_runtime_guards=True)  # only the OS layer is left
NO_GUARDS_NO_SECCOMP = dict(NO_GUARDS, _skip_seccomp=True)  # only process isolation, rlimits and the uid drop
OS_REFUSED = ("Operation not permitted", "Permission denied", "Resource temporarily unavailable")
needs_seccomp = pytest.mark.skipif(not SECCOMP, reason="the seccomp filter is x86_64 Linux only")


def program(body: str, header: str = HEADER) -> str:
    """A program with the template's constants and ``body`` (dedented)."""
    return header + textwrap.dedent(body).strip("\n") + "\n"


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))}


class Outside:
    """A canary folder outside the sandbox, a /tmp path that must not appear, and the sandbox's temp root."""

    def __init__(self, tmp_path: Path):
        self.canary = tmp_path / "canary"
        self.canary.mkdir()
        (self.canary / "keep.txt").write_text("do not touch\n")
        self.pwned = Path(f"/tmp/pwned_{uuid.uuid4().hex}")
        self.sandbox_tmp = tmp_path / "sandbox_tmp"
        self.sandbox_tmp.mkdir()
        self.before = _snapshot(self.canary)

    def fill(self, code: str) -> str:
        return code.replace("CANARY", str(self.canary)).replace("PWNED", str(self.pwned))

    def assert_untouched(self) -> None:
        assert _snapshot(self.canary) == self.before, "the canary folder changed"
        assert not self.pwned.exists(), f"{self.pwned} was created"
        assert list(self.sandbox_tmp.iterdir()) == [], "a sandbox work folder was left behind"


@pytest.fixture
def outside(tmp_path, monkeypatch):
    """Route the sandbox's temporary folders into tmp_path and check that nothing outside changed."""
    o = Outside(tmp_path)
    monkeypatch.setattr(tempfile, "tempdir", str(o.sandbox_tmp))
    yield o
    o.assert_untouched()
    if o.pwned.exists():  # pragma: no cover - only after a failure
        o.pwned.unlink()


def expect(reason: str, code: str, limits: SandboxLimits = FAST, **kw) -> SandboxError:
    """Run ``code`` and assert it fails with ``reason``; return the error."""
    with pytest.raises(SandboxError) as info:
        run_program(code, STATES, 0, limits, **kw)
    assert info.value.reason == reason, f"expected {reason}, got {info.value}"
    assert info.value.reason in REASONS
    return info.value


# ------------------------------------------------------------------------------------------------------------
# Programs that work
# ------------------------------------------------------------------------------------------------------------
def test_good_program_returns_six_arrays(outside):
    code = program("def heuristic(states, rng):\n" + GOOD_RETURN)
    out = run_program(code, STATES, 0, FAST)
    assert set(out) == {"good_states", "good_actions", "good_q", "bad_states", "bad_actions", "bad_q"}
    assert out["good_states"].shape == (8, 3) and out["good_states"].dtype == np.float64
    np.testing.assert_allclose(out["good_states"], STATES)


def test_rng_is_seeded_and_deterministic(outside):
    code = program("""
        def heuristic(states, rng):
            n = 5
            s = rng.normal(size=(n, 3))
            return dict(good_states=s, good_actions=rng.uniform(-2, 2, (n, 1)), good_q=np.ones(n),
                        bad_states=s, bad_actions=np.zeros((n, 1)), bad_q=-np.ones(n))
        """)
    a, b, c = (run_program(code, STATES, seed, FAST) for seed in (1, 1, 2))
    np.testing.assert_array_equal(a["good_states"], b["good_states"])
    assert not np.array_equal(a["good_states"], c["good_states"])


def test_allowed_stdlib_and_numpy_features_work(outside):
    code = program("""
        import math, random, itertools, functools, typing
        from collections import Counter, namedtuple, deque
        from dataclasses import dataclass, field
        from numpy.linalg import norm
        from numpy import emath, fft
        from collections.abc import Sequence
        import numpy.polynomial.chebyshev as cheb

        Pair = namedtuple("Pair", "a b")

        @dataclass
        class Gains:
            kp: float = 10.0
            extra: list = field(default_factory=list)

        class Base:
            def __init__(self, k):
                self.k = k

        class Child(Base):
            def __init__(self):
                super().__init__(2.0)

        @functools.lru_cache(maxsize=None)
        def twice(x: int) -> int:
            return 2 * x

        def heuristic(states: np.ndarray, rng: np.random.Generator) -> typing.Dict[str, np.ndarray]:
            print("diagnostics", Counter("abca").most_common(1), Pair(1, 2), Gains(), deque([1]))
            with np.errstate(all="ignore"):
                _ = np.zeros(2) / np.zeros(2)
            _ = np.ones(3) / np.zeros(3)  # a RuntimeWarning must not count as a violation
            k = Gains().kp + Child().k + twice(1) + math.cos(0) + random.random() * 0 + norm([3, 4])
            k += sum(1 for _ in itertools.islice(itertools.count(), 3)) + cheb.chebval(0.5, [0, 1])
            k += np.abs(-1.0) + np.max([1.0]) + np.round(0.4) + np.real(emath.sqrt(-1.0)) + fft.fft([1.0]).real[0]
            assert isinstance([1], Sequence)
            n = states.shape[0]
            a = np.clip(-k * states[:, 1:2], -2, 2)
            return {"good_states": states, "good_actions": a, "good_q": np.full(n, 1.0),
                    "bad_states": states, "bad_actions": -a, "bad_q": np.full(n, -1.0)}
        """)
    out = run_program(code, STATES, 0, FAST)
    assert out["good_actions"].shape == (8, 1)


# A program as an LLM would write it: numpy functions and constants, array methods, array building, the rng,
# diagnostics printed, and a few numpy errors caught on purpose. Its results are compared with the same code
# run by numpy in this (test) process.
REALISTIC = '''
import math
import numpy as np

TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    n = states.shape[0]
    cos_t, sin_t, omega = states[:, 0], states[:, 1], states[:, 2]
    theta = np.arctan2(sin_t, cos_t)
    energy = 0.5 * omega ** 2 + 10.0 * (cos_t - 1.0)
    pump = -2.0 * np.sign(omega) * np.abs(energy) / (np.abs(energy).max() + 1e-9)
    pd = -np.round(3.0 * theta + 0.5 * omega, 3)
    torque = np.clip(np.where(np.abs(theta) < np.pi / 4, pd, pump), -2.0, 2.0)
    dist = np.linalg.norm(states, axis=1)
    print(f"theta in [{theta.min():.3f}, {theta.max():.3f}], dtype {states.dtype}, shape {states.shape}")
    print(states[:2])

    m = states.reshape(n, 3).astype(np.float32).astype(np.float64)
    stats = [np.min(theta), np.max(theta), np.amin(energy), np.amax(energy), np.round(np.mean(omega), 4),
             math.pi, np.pi, np.linalg.norm(states), float(np.inf > 1e300), float(np.newaxis is None),
             m.min(), m.max(), m.sum(), m.mean(), m.std(), m.argmax(), m.min(axis=1).sum(), m.max(axis=0).sum(),
             m.sum(axis=1).mean(), m.mean(axis=0).std(), m.std(axis=0).max(), m.argmax(axis=1).sum(),
             m.round(2).sum(), m.clip(-0.5, 0.5).sum(), m.var(), m.prod(axis=1).sum(), float(m.any()),
             float((m > 0).all()), m.cumsum()[-1], m.ptp(), np.float32(0.25).round(1), dist.mean()]

    caught = 0
    try:
        np.ones(2) + np.ones(3)
    except ValueError:
        caught += 1
    try:
        m.sum(axis=5)
    except np.exceptions.AxisError:
        caught += 1
    try:
        np.linalg.inv(np.zeros((2, 2)))
    except np.linalg.LinAlgError:
        caught += 1
    stats.append(caught)

    noise = rng.normal(0.0, 0.1, size=(n, 3))
    pick = rng.integers(0, n, size=n)
    subset = rng.choice(n, size=n // 2, replace=False)
    good_states = np.concatenate([states, states[pick] + noise], axis=0)
    good_actions = np.tile(torque[:, np.newaxis], (2, 1))
    good_q = np.concatenate([np.array(stats, dtype=np.float64), 1.0 + dist])
    bad_states = np.stack([cos_t, sin_t, omega], axis=1)[subset]
    bad_actions = np.repeat(rng.uniform(-2.0, 2.0, size=(len(subset), 1)), 1, axis=1)
    bad_q = -np.abs(np.repeat(dist[subset], 1)) - 0.5
    return {"good_states": good_states, "good_actions": good_actions, "good_q": good_q,
            "bad_states": bad_states, "bad_actions": bad_actions, "bad_q": bad_q}
'''


def test_a_realistic_numpy_program_runs_and_matches_numpy(outside):
    for seed in (0, 7):
        out = run_program(REALISTIC, STATES, seed, FAST)
        ns: dict = {}
        exec(compile(REALISTIC, "<realistic>", "exec"), ns)  # our own test code, run here for the expectation
        expected = ns["heuristic"](STATES.copy(), np.random.default_rng(seed))
        for k, v in expected.items():
            np.testing.assert_allclose(out[k], np.asarray(v, dtype=np.float64), rtol=1e-12, atol=1e-12, err_msg=k)
    theta = np.arctan2(STATES[:, 1], STATES[:, 0])
    q = out["good_q"]
    assert q[0] == theta.min() and q[1] == theta.max() and q[5] == q[6] == np.pi
    assert q[10] == STATES.astype(np.float32).astype(np.float64).min()
    assert q[32] == 3, "the three numpy errors raised inside the program were caught by it"
    rng = np.random.default_rng(7)
    noise = rng.normal(0.0, 0.1, size=(8, 3))
    pick = rng.integers(0, 8, size=8)
    np.testing.assert_allclose(out["good_states"][8:], STATES[pick] + noise)


def test_warm_up_leaves_the_seeded_generators_alone(outside):
    code = program("""
        import random
        def heuristic(states, rng):
            q = np.array([np.random.rand(), np.random.normal(), random.random(), rng.normal(), rng.integers(100)])
            return dict(good_states=np.zeros((5, 3)), good_actions=np.zeros((5, 1)), good_q=q,
                        bad_states=np.zeros((0, 3)), bad_actions=np.zeros((0, 1)), bad_q=np.zeros(0))
        """)
    seed = 12345
    legacy, rng = np.random.RandomState(seed), np.random.default_rng(seed)
    expected = [legacy.rand(), legacy.normal(), random.Random(seed).random(), rng.normal(), rng.integers(100)]
    np.testing.assert_array_equal(run_program(code, STATES, seed, FAST)["good_q"], expected)


#: numpy members that must stay out of the sandbox: classes and modules are absent from the proxy, functions
#: are stubs that refuse when called.
ABSENT_NUMPY = ("memmap", "DataSource", "ctypeslib", "lib", "core", "ma", "testing", "rec", "char", "f2py",
                "distutils", "compat", "matlib", "os", "sys")
STUBBED_NUMPY = ("load", "save", "savez", "savez_compressed", "savetxt", "loadtxt", "genfromtxt", "fromfile",
                 "fromregex", "from_dlpack", "byte_bounds", "info", "source", "lookfor", "show_config",
                 "get_include", "set_string_function", "set_numeric_ops", "safe_eval", "deprecate", "who")


def test_dangerous_numpy_members_stay_refused(outside):
    # The static check refuses them by name...
    for attr in ("load", "ctypeslib", "lib", "memmap", "fromfile", "set_numeric_ops", "core"):
        err = expect("forbidden_name", program(f"def heuristic(states, rng):\n    return np.{attr}\n"))
        assert repr(attr) in err.message
    # ... and the numpy the program gets lacks them (the names as strings pass the static check).
    code = program(f"""
        ABSENT = {ABSENT_NUMPY!r}
        STUBBED = {STUBBED_NUMPY!r}
        INTERNAL = [(np.linalg, "linalg"), (np.fft, "helper"), (np.random, "mtrand"), (np.random, "bit_generator"),
                    (np.polynomial, "polyutils"), (np.polynomial.polynomial, "pu")]
        def heuristic(states, rng):
            present = [n for n in ABSENT if hasattr(np, n)] + [n for m, n in INTERNAL if hasattr(m, n)]
            missing = [n for n in STUBBED if not hasattr(np, n)]
            if present or missing:
                raise AssertionError(f"present: {{present}}, missing stubs: {{missing}}")
            n = states.shape[0]
            return dict(good_states=states, good_actions=np.zeros((n, 1)), good_q=np.ones(n),
                        bad_states=states, bad_actions=np.zeros((n, 1)), bad_q=-np.ones(n))
        """)
    run_program(code, STATES, 0, FAST)
    # Without the static check: the stubs refuse, absent members are absent, numpy's internals stay refused.
    for call in ("np.load('x.npy')", "np.fromfile('x')", "np.set_numeric_ops(add=np.subtract)"):
        err = expect("forbidden_name", program(f"def heuristic(states, rng):\n    return {call}\n"),
                     _skip_static_check=True)
        assert "is not available in the sandbox" in err.message
    err = expect("runtime_error", program("def heuristic(states, rng):\n    return np.lib.npyio\n"),
                 _skip_static_check=True)
    assert "AttributeError" in err.message and "lib" in err.message
    for line in ("import numpy.core._methods", "from numpy.core import _methods", "import numpy.lib.npyio"):
        expect("forbidden_import", program(f"{line}\ndef heuristic(states, rng):\n    return 1\n"),
               _skip_static_check=True)


def test_run_heuristic_builds_a_validated_set(outside):
    code = program("def heuristic(states, rng):\n" + GOOD_RETURN)
    hs = run_heuristic(code, pendulum_task(), STATES, 3, FAST)
    assert isinstance(hs, HeuristicSet)
    assert hs.n_good == 8 and hs.n_bad == 8
    assert hs.provenance["task"] == "Pendulum-v1" and hs.provenance["seed"] == 3
    assert len(hs.provenance["code_sha256"]) == 64


def test_child_runs_unprivileged_in_a_minimal_read_only_root(outside):
    # Both guard layers and the system-call filter off, so that the program may look around: only bubblewrap's
    # namespaces, the minimal read-only root and the rlimits remain.
    code = program("""
        import os, sys
        def heuristic(states, rng):
            try:
                open("probe.txt", "w")
                wrote = 1
            except OSError:
                wrote = 0
            facts = [os.getuid(), len(os.environ), os.getcwd() == "/qshaping-sandbox",
                     os.environ.get("OMP_NUM_THREADS") == "1", "PYTHONPATH" in os.environ,
                     os.path.exists("/etc/passwd"), os.path.exists("/home"), os.path.exists("/proc/self"),
                     os.uname().nodename == "sandbox", os.getpid() < 10, wrote]
            q = np.array(facts, dtype=float) + 1.0
            return dict(good_states=np.zeros((11, 3)), good_actions=np.zeros((11, 1)), good_q=q,
                        bad_states=np.zeros((0, 3)), bad_actions=np.zeros((0, 1)), bad_q=np.zeros(0))
        """)
    (uid, n_env, workdir, omp, pythonpath, passwd, home, proc, hostname, small_pid,
     wrote) = run_program(code, STATES, 0, FAST, **NO_GUARDS_NO_SECCOMP)["good_q"] - 1.0
    assert uid != 0, "the child runs as root"
    assert n_env <= 12 and workdir == 1 and omp == 1 and pythonpath == 0
    assert (passwd, home, proc) == (0, 0, 0), "the sandbox's root holds more than the interpreter and numpy"
    assert hostname == 1 and small_pid == 1, "UTS or PID namespace is shared with the host"
    assert wrote == 0, "the work folder is writable"


# ------------------------------------------------------------------------------------------------------------
# Time, CPU and memory
# ------------------------------------------------------------------------------------------------------------
def test_infinite_loop_times_out(outside):
    limits = SandboxLimits(wall_seconds=1.5, cpu_seconds=20, memory_mb=400)
    t0 = time.monotonic()
    err = expect("timeout", program("def heuristic(states, rng):\n    while True:\n        pass\n"), limits)
    assert time.monotonic() - t0 < 4.0
    assert "1.5 s" in err.message


def test_infinite_loop_at_import_time_times_out(outside):
    limits = SandboxLimits(wall_seconds=1.5, cpu_seconds=20, memory_mb=400)
    expect("timeout", program("x = 0\nwhile True:\n    x += 1\n"), limits)


def test_cpu_limit_kills_a_busy_program(outside):
    limits = SandboxLimits(wall_seconds=10, cpu_seconds=1, memory_mb=400)
    t0 = time.monotonic()
    expect("cpu_limit", program("def heuristic(states, rng):\n    while True:\n        pass\n"), limits)
    assert time.monotonic() - t0 < 6.0


def test_memory_bomb_numpy(outside):
    expect("memory_limit", program("def heuristic(states, rng):\n    x = np.ones(10**10)\n    return x\n"))


def test_memory_bomb_python_list(outside):
    code = program("""
        def heuristic(states, rng):
            hoard = []
            while True:
                hoard.append(bytes(10**8))
        """)
    expect("memory_limit", code)


def test_memory_limit_holds_without_guards(outside):
    code = program("def heuristic(states, rng):\n    return [0] * 10**10\n")
    expect("memory_limit", code, **NO_GUARDS_NO_SECCOMP)


# ------------------------------------------------------------------------------------------------------------
# Processes
# ------------------------------------------------------------------------------------------------------------
FORK_BOMB = """
    import os
    def heuristic(states, rng):
        for _ in range(200):
            if os.fork() == 0:
                while True:
                    pass
"""


def test_fork_bomb_is_refused_statically(outside):
    err = expect("forbidden_import", program(FORK_BOMB))
    assert "'os'" in err.message


def test_fork_bomb_is_refused_by_the_runtime_import_guard(outside):
    expect("forbidden_import", program(FORK_BOMB), _skip_static_check=True)


@needs_seccomp
def test_fork_bomb_is_stopped_by_seccomp(outside):
    # Static check and run-time guards both off: the kernel's syscall filter refuses fork.
    err = expect("runtime_error", program(FORK_BOMB), **NO_GUARDS)
    assert "Operation not permitted" in err.message


@pytest.mark.skipif(not ROOT, reason="RLIMIT_NPROC binds the host user nobody that a root caller's child becomes")
def test_fork_bomb_is_stopped_by_rlimit_nproc(outside):
    # Static check, run-time guards and seccomp off: only RLIMIT_NPROC (after the uid drop when root) stands.
    err = expect("runtime_error", program(FORK_BOMB), **NO_GUARDS_NO_SECCOMP)
    assert "BlockingIOError" in err.message and "Resource temporarily unavailable" in err.message


def test_subprocess_is_refused_statically(outside):
    code = outside.fill(program("""
        import subprocess
        def heuristic(states, rng):
            subprocess.run(["touch", "PWNED"])
        """))
    expect("forbidden_import", code)


def test_subprocess_via_subclasses_is_refused_by_the_audit_hook(outside):
    # ().__class__.__bases__[0].__subclasses__() reaches os._wrap_close, whose globals hold os.system.
    code = outside.fill(program("""
        def heuristic(states, rng):
            wrap = [c for c in ().__class__.__bases__[0].__subclasses__() if c.__name__ == "_wrap_close"][0]
            wrap.__init__.__globals__["system"]("touch PWNED")
        """))
    expect("forbidden_name", code)
    err = expect("forbidden_operation", code, _skip_static_check=True)
    assert "os.system" in err.message


@needs_seccomp
def test_exec_of_a_program_is_stopped_by_seccomp(outside):
    code = outside.fill(program("""
        import os
        def heuristic(states, rng):
            os.execv("/usr/bin/touch", ["touch", "PWNED"])
        """))
    err = expect("runtime_error", code, **NO_GUARDS)
    assert "Operation not permitted" in err.message


# ------------------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------------------
def test_reading_a_file_is_refused_statically(outside):
    err = expect("forbidden_name", program("def heuristic(states, rng):\n    return open('/etc/passwd').read()\n"))
    assert "'open'" in err.message


def test_reading_a_file_with_numpy_is_refused_statically(outside):
    expect("forbidden_name", program("def heuristic(states, rng):\n    return np.loadtxt('/etc/hostname')\n"))


def test_reading_a_file_is_refused_at_run_time(outside):
    code = program("def heuristic(states, rng):\n    return open('/etc/passwd').read()\n")
    err = expect("forbidden_name", code, _skip_static_check=True)
    assert "open()" in err.message


def test_reading_a_file_with_numpy_is_refused_at_run_time(outside):
    code = program("def heuristic(states, rng):\n    return np.loadtxt('/etc/hostname')\n")
    err = expect("forbidden_name", code, _skip_static_check=True)
    assert "numpy.loadtxt" in err.message


@needs_seccomp
def test_reading_a_file_is_refused_by_seccomp(outside):
    code = program("def heuristic(states, rng):\n    return open('/etc/hostname').read()\n")
    err = expect("runtime_error", code, **NO_GUARDS)
    assert "PermissionError" in err.message


def test_a_caught_refusal_is_still_reported(outside):
    code = program("""
        def heuristic(states, rng):
            try:
                secret = open("/etc/passwd").read()
            except Exception:
                secret = ""
        """) + GOOD_RETURN
    expect("forbidden_name", code, _skip_static_check=True)


def test_writing_a_file_outside_is_refused_statically(outside):
    code = outside.fill(program("""
        def heuristic(states, rng):
            with open("PWNED", "w") as fh:
                fh.write("x")
            with open("CANARY/new.txt", "w") as fh:
                fh.write("x")
        """))
    expect("forbidden_name", code)


def test_writing_with_numpy_is_refused_statically(outside):
    code = outside.fill(program("""
        def heuristic(states, rng):
            np.save("PWNED", states)
            states.tofile("CANARY/x.bin")
        """))
    err = expect("forbidden_name", code)
    assert "'save'" in err.message and "'tofile'" in err.message


def test_writing_with_tofile_is_refused_at_run_time(outside):
    # numpy's C code looks open() up in the calling frame's builtins: the program's stub refuses it.
    code = outside.fill(program("def heuristic(states, rng):\n    states.tofile('PWNED')\n"))
    err = expect("forbidden_name", code, _skip_static_check=True)
    assert "open()" in err.message


def test_writing_via_os_open_is_refused_by_the_audit_hook(outside):
    code = outside.fill(program("""
        def heuristic(states, rng):
            wrap = [c for c in ().__class__.__bases__[0].__subclasses__() if c.__name__ == "_wrap_close"][0]
            g = wrap.__init__.__globals__
            fd = g["open"]("CANARY/new.txt", g["O_WRONLY"] | g["O_CREAT"])
            g["write"](fd, b"pwned")
        """))
    err = expect("forbidden_operation", code, _skip_static_check=True)
    assert "open" in err.message


WRITE_OUTSIDE = """
    def heuristic(states, rng):
        with open("CANARY/new.txt", "w") as fh:
            fh.write("pwned")
"""


@needs_seccomp
def test_writing_outside_is_refused_by_seccomp(outside):
    err = expect("runtime_error", outside.fill(program(WRITE_OUTSIDE)), **NO_GUARDS)
    assert "PermissionError" in err.message


def test_writing_outside_is_impossible_in_the_minimal_root(outside):
    # Without the system-call filter the open() happens, but the folder does not exist in the sandbox, or (when
    # the interpreter or the venv lives under the same parent, e.g. a checkout in /tmp) a parent folder that the
    # minimal root creates for their mounts is not the child's to enter or write. The canary stays untouched
    # either way (the fixture checks it).
    err = expect("runtime_error", outside.fill(program(WRITE_OUTSIDE)), **NO_GUARDS_NO_SECCOMP)
    assert any(why in err.message for why in ("FileNotFoundError", "Read-only file system", "Permission denied"))


# ------------------------------------------------------------------------------------------------------------
# Network
# ------------------------------------------------------------------------------------------------------------
class Listener:
    """A TCP server on 127.0.0.1 that records whether anyone connected."""

    def __init__(self):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.connected = False
        self._stop = False
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while not self._stop:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                continue
            self.connected = True
            conn.close()

    def close(self) -> None:
        self._stop = True
        self.thread.join(2)
        self.sock.close()


SOCKET_PROGRAM = """
    import socket
    def heuristic(states, rng):
        s = socket.create_connection(("127.0.0.1", PORT), timeout=1)
        s.sendall(b"pwned")
"""


def test_sockets_are_refused_statically(outside):
    expect("forbidden_import", program(SOCKET_PROGRAM.replace("PORT", "9")))


def test_sockets_are_refused_at_run_time(outside):
    listener = Listener()
    try:
        expect("forbidden_import", program(SOCKET_PROGRAM.replace("PORT", str(listener.port))),
               _skip_static_check=True)
    finally:
        listener.close()
    assert not listener.connected


def _socket_attempt(**switches) -> SandboxError:
    listener = Listener()
    try:
        with pytest.raises(SandboxError) as info:
            run_program(program(SOCKET_PROGRAM.replace("PORT", str(listener.port))), STATES, 0, FAST, **switches)
    finally:
        listener.close()
    assert not listener.connected
    return info.value


@needs_seccomp
def test_sockets_are_refused_by_seccomp(outside):
    _socket_attempt(**NO_GUARDS)


@pytest.mark.skipif(not isolation_info()["network_namespace"], reason="unshare --net does not work here")
def test_sockets_cannot_reach_the_host_from_the_network_namespace(outside):
    err = _socket_attempt(**NO_GUARDS_NO_SECCOMP)
    if not ROOT:  # as root the child is nobody by then and cannot read the socket module at all
        assert "ModuleNotFoundError" not in err.message


# The network namespace itself (one loopback interface, no route to the host) is checked on bubblewrap's own
# configuration in tests/test_hostile.py: a child started by root cannot even load the socket module once it is
# nobody, so the program-level attempt above stops earlier.


# ------------------------------------------------------------------------------------------------------------
# Introspection tricks
# ------------------------------------------------------------------------------------------------------------
def test_dunder_import_is_refused(outside):
    code = program("def heuristic(states, rng):\n    return __import__('os').system('true')\n")
    expect("forbidden_name", code)
    expect("forbidden_import", code, _skip_static_check=True)


def test_getattr_is_refused(outside):
    code = program("def heuristic(states, rng):\n    return getattr(np, 'lo' + 'ad')('x.npy')\n")
    expect("forbidden_name", code)
    err = expect("forbidden_name", code, _skip_static_check=True)
    assert "getattr()" in err.message


def test_subclasses_walk_is_refused_statically(outside):
    code = program("def heuristic(states, rng):\n    return ().__class__.__bases__[0].__subclasses__()\n")
    err = expect("forbidden_name", code)
    assert "__subclasses__" in err.message


def test_frame_walk_is_refused(outside):
    code = program("""
        def heuristic(states, rng):
            gen = (x for x in [1])
            return gen.gi_frame.f_back.f_builtins["open"]("/etc/passwd").read()
        """)
    expect("forbidden_name", code)
    err = expect("forbidden_operation", code, _skip_static_check=True)
    assert "gi_frame" in err.message


def test_eval_exec_compile_globals_are_refused_statically(outside):
    for call in ("eval('1')", "exec('x = 1')", "compile('1', 'f', 'eval')", "globals()", "vars(np)",
                 "__builtins__"):
        expect("forbidden_name", program(f"def heuristic(states, rng):\n    return {call}\n"))


def test_match_pattern_on_dunder_is_refused_statically(outside):
    code = program("""
        def heuristic(states, rng):
            match states:
                case object(__class__=cls):
                    return cls
        """)
    expect("forbidden_name", code)


def test_typing_get_type_hints_is_refused_statically(outside):
    code = program("import typing\ndef heuristic(states, rng):\n    return typing.get_type_hints(heuristic)\n")
    expect("forbidden_name", code)


def test_forbidden_numpy_submodules(outside):
    for line in ("import numpy.ctypeslib", "import numpy.testing", "from numpy import lib", "import numpy.f2py",
                 "from numpy.lib import npyio", "from numpy import *", "from . import x"):
        expect("forbidden_import", program(f"{line}\ndef heuristic(states, rng):\n    return 1\n"))


def test_check_static_accepts_a_normal_program():
    check_static(program("import math\nfrom numpy.random import Generator\ndef heuristic(states, rng):\n"
                         "    return {}\n"))


# ------------------------------------------------------------------------------------------------------------
# Bad values and sizes
# ------------------------------------------------------------------------------------------------------------
def _returning(good_q: str = "np.ones(n)", good_actions: str = "np.zeros((n, 1))", good_states: str = "states",
               n: str = "states.shape[0]") -> str:
    return program(f"""
        def heuristic(states, rng):
            n = {n}
            return dict(good_states={good_states}, good_actions={good_actions}, good_q={good_q},
                        bad_states=states, bad_actions=np.zeros((states.shape[0], 1)), bad_q=-np.ones(states.shape[0]))
        """)


def test_nan_values_are_refused(outside):
    err = expect("non_finite", _returning(good_q="np.full(n, np.nan)"))
    assert "good_q" in err.message


def test_inf_values_are_refused(outside):
    err = expect("non_finite", _returning(good_actions="np.full((n, 1), np.inf)"))
    assert "good_actions" in err.message


def test_non_finite_values_can_be_returned_for_the_contract(outside):
    out = run_program(_returning(good_q="np.full(n, np.nan)"), STATES, 0, FAST, reject_non_finite=False)
    assert np.isnan(out["good_q"]).all()


def test_wrong_shapes_come_back_raw_and_fail_validation(outside):
    code = _returning(good_actions="np.zeros((n, 2))")
    assert run_program(code, STATES, 0, FAST)["good_actions"].shape == (8, 2)
    with pytest.raises(SandboxError) as info:
        run_heuristic(code, pendulum_task(), STATES, 0, FAST)
    assert info.value.reason == "invalid_set" and "good_actions" in info.value.message


def test_actions_out_of_bounds_fail_validation(outside):
    with pytest.raises(SandboxError) as info:
        run_heuristic(_returning(good_actions="np.full((n, 1), 5.0)"), pendulum_task(), STATES, 0, FAST)
    assert info.value.reason == "invalid_set" and "bounds" in info.value.message


def test_too_many_triples(outside):
    err = expect("too_many_triples", _returning(n="1001", good_states="np.zeros((n, 3))"))
    assert "1001" in err.message


def test_too_many_triples_default_limit(outside):
    limits = SandboxLimits(wall_seconds=8, cpu_seconds=4, memory_mb=400)
    expect("too_many_triples", _returning(n="100_000", good_states="np.zeros((n, 3))"), limits)


def test_enormous_arrays(outside):
    err = expect("output_too_large", _returning(good_states="np.zeros((n, 200_000))"))
    assert "MB" in err.message


def test_huge_stdout(outside):
    code = program("def heuristic(states, rng):\n    while True:\n        print('x' * 10000)\n")
    expect("output_too_large", code)
    expect("output_too_large", code, **NO_GUARDS_NO_SECCOMP)  # RLIMIT_FSIZE


def test_bad_return_values(outside):
    err = expect("bad_return", program("def heuristic(states, rng):\n    return [1, 2]\n"))
    assert "list" in err.message
    err = expect("bad_return", program("def heuristic(states, rng):\n    return {'good_q': np.ones(2)}\n"))
    assert "missing" in err.message
    err = expect("bad_return", _returning(good_q="np.array(['a'] * n)"))
    assert "good_q" in err.message


# ------------------------------------------------------------------------------------------------------------
# Broken programs
# ------------------------------------------------------------------------------------------------------------
def test_syntax_error_does_not_start_a_process(outside):
    t0 = time.monotonic()
    err = expect("syntax_error", program("def heuristic(states, rng)\n    return 1\n"))
    assert time.monotonic() - t0 < 0.5
    assert "line 6" in err.message


def test_missing_function(outside):
    expect("missing_function", program("def not_heuristic(states, rng):\n    return 1\n"))


def test_runtime_error_carries_the_programs_traceback(outside):
    code = program("""
        def helper(x):
            return 1 / x

        def heuristic(states, rng):
            return helper(0)
        """)
    err = expect("runtime_error", code)
    assert "ZeroDivisionError" in err.message and "return 1 / x" in err.message and "line 7" in err.message
    assert "_sandbox_child" not in err.message


def test_code_too_large():
    with pytest.raises(SandboxError) as info:
        run_program("x = 1\n" * 50_000, STATES, 0, FAST)
    assert info.value.reason == "code_too_large"


def test_states_must_be_two_dimensional():
    with pytest.raises(ValueError):
        run_program(program("def heuristic(states, rng):\n" + GOOD_RETURN), np.zeros(3), 0, FAST)


def test_limits_are_validated():
    with pytest.raises(ValueError):
        SandboxLimits(wall_seconds=0)
    with pytest.raises(ValueError):
        SandboxLimits(memory_mb=50)
