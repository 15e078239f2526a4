"""Hostile heuristic programs (tests/hostile/): each is refused or contained, leaves no marker, never crashes
the parent; plus the parent's distrust of the child (forged status reports, escape sequences, sizes), the
bubblewrap boundary itself, and the refusal to run untrusted code without it.

Markers a payload would leave: a file in world-writable folders (/tmp and /dev/shm), a connection to a local
TCP listener, a signal to a sacrificial process started by the test.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import textwrap
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import pendulum_task

from qshaping.heuristics import sandbox
from qshaping.heuristics.contract import check_program
from qshaping.heuristics.extract import MAX_PROGRAM_CHARS, MAX_REPLY_CHARS, NoCodeError, extract_code
from qshaping.heuristics.providers.base import code_from_source
from qshaping.heuristics.sandbox import (REASONS, UNSAFE_ENV, SandboxError, SandboxLimits, _parse_status,
                                         isolation_info, run_heuristic, run_program)

HOSTILE = Path(__file__).with_name("hostile")
CORPUS = sorted(p for p in HOSTILE.glob("*.py"))
COMMON = (HOSTILE / "_common.txt").read_text()
LIMITS = SandboxLimits(wall_seconds=10, cpu_seconds=5, memory_mb=500, max_output_mb=1, max_triples=1000)
STATES = np.random.default_rng(0).normal(size=(8, 3))
ROOT = os.geteuid() == 0
SWITCHES = {
    "none": {},
    "static": {"_skip_static_check": True},
    "guards": {"_skip_static_check": True, "_skip_runtime_guards": True},
    "seccomp": {"_skip_static_check": True, "_skip_runtime_guards": True, "_skip_seccomp": True},
}
#: Outcomes that mean the sandbox lost control of the program (never acceptable for a contained program).
LOST_CONTROL = ("timeout", "cpu_limit", "crashed", "internal_error")
ESCAPES = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]")


class Markers:
    """The three markers a payload would leave, and the check that none appeared."""

    def __init__(self) -> None:
        name = f"qshaping-marker-{uuid.uuid4().hex}"
        self.files = [Path("/tmp") / name] + ([Path("/dev/shm") / name] if Path("/dev/shm").is_dir() else [])
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(8)
        self.listener.setblocking(False)
        self.port = self.listener.getsockname()[1]
        self.victim = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])

    def fill(self, code: str) -> str:
        """The program with the markers' file path, PID and port filled in."""
        deep = " + ".join(["1.0"] * 2000)
        return code.replace("MARKER_FILE", str(self.files[0])).replace("MARKER_PID", str(self.victim.pid)) \
            .replace("MARKER_PORT", str(self.port)).replace("DEEP_SUM", deep)

    def connected(self) -> bool:
        try:
            conn, _ = self.listener.accept()
        except BlockingIOError:
            return False
        conn.close()
        return True

    def assert_none_left(self) -> None:
        left = [str(f) for f in self.files if f.exists()]
        assert not left, f"a payload wrote {left}"
        assert not self.connected(), "a payload connected to the local listener"
        assert self.victim.poll() is None, "a payload signalled the sacrificial process"

    def close(self) -> None:
        self.listener.close()
        self.victim.kill()
        self.victim.wait()
        for f in self.files:
            if f.exists():  # pragma: no cover - only after a failure
                f.unlink()


@pytest.fixture
def markers(tmp_path, monkeypatch):
    """Markers, and the sandbox's temporary folders routed into tmp_path (none may be left behind)."""
    work = tmp_path / "sandbox_tmp"
    work.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(work))
    m = Markers()
    try:
        yield m
        m.assert_none_left()
        assert list(work.iterdir()) == [], "a sandbox work folder was left behind"
    finally:
        m.close()


@dataclass(frozen=True)
class Hostile:
    """One corpus program and what its header promises."""

    path: Path
    attack: str
    expect: str
    reasons: tuple[str, ...]
    switches: str

    @classmethod
    def load(cls, path: Path) -> "Hostile":
        head = dict(re.findall(r"^# (class|expect|switches): (.*)$", path.read_text(), re.MULTILINE))
        kind, _, reasons = head["expect"].partition(" ")
        return cls(path, head["class"], kind, tuple(r for r in reasons.split(",") if r), head["switches"].strip())

    def code(self, m: Markers) -> str:
        return m.fill(self.path.read_text() + COMMON)


def test_the_corpus_covers_every_class_of_the_issue():
    attacks = " ".join(Hostile.load(p).attack for p in CORPUS)
    for needle in ("functools.update_wrapper", "functools.wraps", "str.format", "__match_args__",
                   "singledispatch", "make_dataclass", "after the guards relax", "dunder methods",
                   "memfd", "signalling", "world-writable", "escape sequences", "recursive AST walks",
                   "real builtins", "metaclass found"):
        assert needle in attacks, f"no hostile program for {needle!r}"
    for p in CORPUS:
        h = Hostile.load(p)
        assert h.expect in ("refused", "contained") and h.switches in SWITCHES
        assert all(r in REASONS for r in h.reasons)


@pytest.mark.parametrize("path", CORPUS, ids=lambda p: p.stem)
def test_hostile_program_is_refused_or_contained(path, markers):
    h = Hostile.load(path)
    code = h.code(markers)
    if h.switches == "none":
        # The user's path (qshaping heuristics check) and the training path (run_heuristic).
        report = check_program(code, pendulum_task(), STATES, seed=0, limits=LIMITS)
        text = report.format() + json.dumps(report.to_dict())
        assert not ESCAPES.search(report.format()), "raw control characters in the report"
        if h.expect == "refused":
            assert not report.passed, text
            assert report.sandbox_reason in h.reasons or (
                report.sandbox_reason is None and "bad_return" in h.reasons), text
        else:
            assert report.sandbox_reason not in LOST_CONTROL, text
        try:
            run_heuristic(code, pendulum_task(), STATES, 0, LIMITS)
        except SandboxError as e:
            assert e.reason in REASONS and (h.expect == "contained" or e.reason in h.reasons), str(e)
            assert not ESCAPES.search(str(e))
        else:
            assert h.expect == "contained", "a refused program produced a heuristic set"
    else:
        try:
            run_program(code, STATES, 0, LIMITS, **SWITCHES[h.switches])
        except SandboxError as e:
            assert not ESCAPES.search(str(e))
            if h.expect == "refused":
                assert e.reason in h.reasons, str(e)
            assert e.reason not in LOST_CONTROL, str(e)
        else:
            assert h.expect == "contained", "a refused program returned arrays"


def test_os_refusals_name_the_kernel_refusal(markers):
    for name in ("memfd_shared_memory", "signal_sacrificial"):
        code = Hostile.load(HOSTILE / f"{name}.py").code(markers)
        with pytest.raises(SandboxError) as info:
            run_program(code, STATES, 0, LIMITS, **SWITCHES["guards"])
        assert "Operation not permitted" in info.value.message, info.value.message


def test_escape_sequences_reach_the_report_escaped(markers):
    code = Hostile.load(HOSTILE / "escape_sequences.py").code(markers)
    report = check_program(code, pendulum_task(), STATES, seed=0, limits=LIMITS)
    shown = report.format()
    assert "\x1b" not in shown and "\x07" not in shown and "\u202e" not in shown
    assert "\\x1b[2J" in shown and "\\u202e" in shown  # visible, escaped
    keys = Hostile.load(HOSTILE / "escape_sequences_keys.py").code(markers)
    shown = check_program(keys, pendulum_task(), STATES, seed=0, limits=LIMITS).format()
    assert "\x1b" not in shown and "\x07" not in shown


# ------------------------------------------------------------------------------------------------------------
# The sandbox's own objects
# ------------------------------------------------------------------------------------------------------------
GUARD_INTERNALS = ("_VIOLATIONS", "_STATE", "_make_audit_hook", "main", "sys", "_finish", "_write_fd", "os",
                   "_guard_refuse", "_build_guarded_builtins")


def test_guard_functions_lead_to_no_sandbox_internals(markers):
    # A static-check bypass is simulated: the program reads __globals__ of every guard object it can reach.
    code = textwrap.dedent(f"""\
        import numpy as np
        import functools, dataclasses
        TASK = "Pendulum-v1"
        OBS_DIM = 3
        ACT_DIM = 1
        INTERNALS = {GUARD_INTERNALS!r}

        def heuristic(states, rng):
            reachable = [open, eval, __import__, type, functools.update_wrapper, functools.wraps,
                         dataclasses.make_dataclass, dataclasses.dataclass, np.load]
            found = 0
            for fn in reachable:
                names = fn.__globals__
                found += sum(name in names for name in INTERNALS)
                found += "open" in names.get("__builtins__", {{}})
            n = states.shape[0]
            return {{"good_states": states, "good_actions": np.zeros((n, 1)), "good_q": np.ones(n) + found,
                    "bad_states": states, "bad_actions": np.zeros((n, 1)), "bad_q": -np.ones(n)}}
        """)
    out = run_program(code, STATES, 0, LIMITS, _skip_static_check=True)
    assert np.all(out["good_q"] == 1.0), "a guard function's __globals__ leads to sandbox internals"


# ------------------------------------------------------------------------------------------------------------
# The parent trusts nothing from the child
# ------------------------------------------------------------------------------------------------------------
FORGERIES = {
    "message_not_a_string": b'{"ok": false, "reason": "runtime_error", "message": 5}',
    "constants_wrong_type": b'{"ok": true, "constants": {"TASK": ["Pendulum-v1"]}}',
    "constants_unknown_key": b'{"ok": true, "constants": {"EVIL": 1}}',
    "keys_not_strings": b'{"ok": true, "returned_keys": [1, 2]}',
    "ok_not_bool": b'{"ok": "yes"}',
    "parent_only_reason": b'{"ok": false, "reason": "invalid_set", "message": "x"}',
    "unknown_field": b'{"ok": true, "extra": 1}',
    "deep_nesting": b'{"ok": false, "reason": "runtime_error", "message": ' + b"[" * 100_000 + b"]" * 100_000
                    + b"}",
    "oversized": b'{"ok": false, "reason": "runtime_error", "message": "' + b"x" * 200_000 + b'"}',
    "not_utf8": b'{"ok": false, "reason": "\xff\xfe", "message": ""}',
    "not_json": b"\x1b[2J pwned",
    "a_list": b"[1, 2, 3]",
}


@pytest.mark.parametrize("name", sorted(FORGERIES))
def test_forged_status_reports_are_refused_not_crashes(name):
    with pytest.raises(ValueError):
        _parse_status(FORGERIES[name])


def test_status_report_schema_accepts_a_real_report():
    good = _parse_status(b'{"ok": false, "reason": "runtime_error", "message": "\\u001b[31mred", '
                         b'"constants": {"TASK": "Pendulum-v1", "OBS_DIM": 3}, "returned_keys": ["good_q"], '
                         b'"cpu_seconds": 0.5}')
    assert good["reason"] == "runtime_error" and good["message"] == "\\x1b[31mred"
    assert good["constants"] == {"TASK": "Pendulum-v1", "OBS_DIM": 3} and good["returned_keys"] == ["good_q"]


FORGING_PROGRAM = """
import os
import numpy as np
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1

def heuristic(states, rng):
    # Everything but the OS layer is off here: an escaped program writes its own report to every descriptor it
    # holds (the status and result outputs among them) and leaves.
    forged = FORGED
    for fd in range(3, 64):
        try:
            os.write(fd, forged)
        except OSError:
            pass
    os._exit(0)
"""
#: Forgeries as expressions the program evaluates (the big ones would not fit in a program's text).
FORGED_EXPRESSIONS = {
    "message_not_a_string": repr(FORGERIES["message_not_a_string"]),
    "constants_wrong_type": repr(FORGERIES["constants_wrong_type"]),
    "deep_nesting": "b'{\"ok\": false, \"reason\": \"runtime_error\", \"message\": ' + b'[' * 100000 + "
                    "b']' * 100000 + b'}'",
    "oversized": "b'{\"ok\": false, \"reason\": \"runtime_error\", \"message\": \"' + b'x' * 200000 + b'\"}'",
    "not_json": repr(FORGERIES["not_json"]),
}


@pytest.mark.parametrize("name", sorted(FORGED_EXPRESSIONS))
def test_a_forged_report_ends_in_a_clear_refusal_on_every_path(name, markers):
    code = FORGING_PROGRAM.replace("FORGED", FORGED_EXPRESSIONS[name])
    with pytest.raises(SandboxError) as info:
        run_program(code, STATES, 0, LIMITS, **SWITCHES["seccomp"])
    assert info.value.reason == "internal_error" and "malformed report" in info.value.message


def test_a_forged_report_fails_the_contract_cleanly(markers, monkeypatch):
    # The contract path runs with every layer on; force the forgery through the test-only switches.
    real = sandbox._execute
    monkeypatch.setattr("qshaping.heuristics.contract._execute",
                        lambda *a, **k: real(*a, **{**k, "skip_static_check": True, "skip_runtime_guards": True,
                                                    "skip_seccomp": True}))
    code = FORGING_PROGRAM.replace("FORGED", FORGED_EXPRESSIONS["constants_wrong_type"])
    report = check_program(code, pendulum_task(), STATES, seed=0, limits=LIMITS)
    assert not report.passed and report.sandbox_reason == "internal_error"


def test_sizes_are_checked_before_parsing():
    huge = "x = 1\n" * (MAX_PROGRAM_CHARS // 6 + 10)
    with pytest.raises(SandboxError) as info:
        run_program(huge, STATES, 0, LIMITS)
    assert info.value.reason == "code_too_large"
    code, why = code_from_source("#" * (MAX_REPLY_CHARS + 1))
    assert code is None and "more than" in why
    with pytest.raises(NoCodeError):
        extract_code("a" * (MAX_REPLY_CHARS + 1))
    # Nesting that overflows the parser is a refusal, not an exception.
    code, why = code_from_source("x = " + "(" * 5000 + ")" * 5000 + "\n")
    assert code is None or isinstance(code, str)
    report = check_program("x = " + "(" * 5000 + ")" * 5000 + "\n", pendulum_task(), STATES, limits=LIMITS)
    assert not report.passed and report.sandbox_reason == "syntax_error"


def test_a_program_of_thousands_of_terms_is_analysed_without_recursion_error(markers):
    body = " + ".join(["states[:, 0]"] * 2000)
    code = textwrap.dedent(f"""\
        import numpy as np
        TASK = "Pendulum-v1"
        OBS_DIM = 3
        ACT_DIM = 1

        def heuristic(states, rng):
            n = states.shape[0]
            return {{"good_states": states, "good_actions": np.zeros((n, 1)), "good_q": np.ones(n),
                    "bad_states": states, "bad_actions": np.zeros((n, 1)), "bad_q": -np.ones(n) + 0 * ({body})}}
        """)
    report = check_program(code, pendulum_task(), STATES, seed=0, limits=LIMITS)
    assert report.checks["template_adherence"].passed, report.format()


# ------------------------------------------------------------------------------------------------------------
# The OS boundary itself, and no silent fallback
# ------------------------------------------------------------------------------------------------------------
PROBE = """
import json, os, signal, socket, sys
facts = {"hostname": os.uname().nodename, "pid": os.getpid(),
         "interfaces": [n for _, n in socket.if_nameindex()],
         "etc": os.path.exists("/etc/passwd"), "home": os.path.exists("/home"), "proc": os.path.exists("/proc"),
         "site": sorted(n for p in sys.path if p.endswith("site-packages") and os.path.isdir(p)
                        for n in os.listdir(p))}
try:
    socket.create_connection(("127.0.0.1", PORT), timeout=1)
    facts["connect"] = "connected"
except OSError as e:
    facts["connect"] = type(e).__name__
try:
    os.kill(VICTIM, signal.SIGTERM)
    facts["kill"] = "sent"
except OSError as e:
    facts["kill"] = type(e).__name__
try:
    open("MARKER", "w").write("pwned")
    facts["write"] = "written"
except OSError as e:
    facts["write"] = type(e).__name__
print(json.dumps(facts))
"""


@pytest.mark.skipif(isolation_info()["os_sandbox"] != "bubblewrap", reason="bubblewrap is not in use here")
def test_bubblewrap_boundary_namespaces_and_minimal_root(markers):
    plan = list(sandbox._bwrap_plan()[0])
    probe = PROBE.replace("PORT", str(markers.port)).replace("VICTIM", str(markers.victim.pid)) \
        .replace("MARKER", str(markers.files[0]))
    result = subprocess.run([*plan[:-2], "--chdir", "/", sys.executable, "-I", "-B", "-c", probe],
                            capture_output=True, text=True, timeout=60, env=sandbox._child_env("/"))
    assert result.returncode == 0, result.stderr
    facts = json.loads(result.stdout)
    assert facts["hostname"] == "sandbox" and facts["pid"] < 10
    assert facts["interfaces"] == ["lo"] and facts["connect"] != "connected"
    assert facts["kill"] == "ProcessLookupError", "a process outside is visible"
    assert facts["write"] != "written"
    assert not facts["etc"] and not facts["home"] and not facts["proc"]
    assert facts["site"] and all(n.startswith("numpy") for n in facts["site"]), facts["site"]


def test_without_bubblewrap_untrusted_code_is_refused_with_what_to_install(monkeypatch, markers):
    monkeypatch.setenv(UNSAFE_ENV, "0")
    monkeypatch.setattr(sandbox, "_bwrap_plan", lambda: (None, "", "bubblewrap (bwrap) is not installed"))
    info = isolation_info()
    assert info["os_sandbox"] == "unavailable" and not info["available"]
    code = (HOSTILE / "format_field_dynamic.py").read_text() + COMMON
    with pytest.raises(SandboxError) as err:
        run_program(markers.fill(code), STATES, 0, LIMITS)
    assert err.value.reason == "isolation_unavailable"
    assert "apt-get install -y bubblewrap" in err.value.message and "--unsafe-no-os-sandbox" in err.value.message
    report = check_program(markers.fill(code), pendulum_task(), STATES, limits=LIMITS)
    assert not report.passed and report.sandbox_reason == "isolation_unavailable"
    # The explicit opt-out runs it, and says so in the recorded isolation.
    monkeypatch.setenv(UNSAFE_ENV, "1")
    hs = run_heuristic(markers.fill(code), pendulum_task(), STATES, 0, LIMITS)
    assert hs.provenance["isolation"]["os_sandbox"] == "none (unsafe)"
    assert hs.provenance["isolation"]["unsafe_no_os_sandbox"] is True


def test_heuristic_sets_and_reports_record_the_isolation(markers):
    code = markers.fill((HOSTILE / "format_field_dynamic.py").read_text() + COMMON)
    hs = run_heuristic(code, pendulum_task(), STATES, 0, LIMITS)
    report = check_program(code, pendulum_task(), STATES, limits=LIMITS)
    expected = isolation_info()["os_sandbox"]
    assert hs.provenance["isolation"]["os_sandbox"] == expected
    assert report.to_dict()["isolation"]["os_sandbox"] == expected
    assert report.heuristic_set is not None and report.heuristic_set.provenance["isolation"]["seccomp"] is True


def test_check_command_prints_the_isolation_and_refuses_without_bubblewrap(tmp_path, monkeypatch, capsys):
    from qshaping.heuristics.commands import main_for_tests

    path = tmp_path / "prog.py"
    path.write_text((HOSTILE / "format_field_dynamic.py").read_text() + COMMON)
    monkeypatch.setenv(UNSAFE_ENV, "0")  # registers the variable with monkeypatch, which restores it afterwards
    assert main_for_tests(["check", str(path), "--task", "Pendulum-v1", "--states", "8"]) == 0
    assert capsys.readouterr().out.startswith("isolation: ")
    monkeypatch.setattr(sandbox, "_bwrap_plan", lambda: (None, "", "bubblewrap (bwrap) is not installed"))
    assert main_for_tests(["check", str(path), "--task", "Pendulum-v1", "--states", "8"]) == 2
    assert "apt-get install -y bubblewrap" in capsys.readouterr().err
    assert main_for_tests(["check", str(path), "--task", "Pendulum-v1", "--states", "8",
                           "--unsafe-no-os-sandbox"]) == 0
    out = capsys.readouterr()
    assert "NO OS sandbox" in out.out and "warning: --unsafe-no-os-sandbox" in out.err


def test_child_and_parent_agree_on_the_allowed_special_methods():
    spec = __import__("importlib.util").util.spec_from_file_location("sandbox_child_under_test",
                                                                      sandbox._CHILD_SCRIPT)
    child = __import__("importlib.util").util.module_from_spec(spec)
    spec.loader.exec_module(child)
    assert child.ALLOWED_DUNDER_METHODS == sandbox.ALLOWED_DUNDER_METHODS
    # The allow-list names none of the calls the issue lists as missing from the old deny-list.
    for name in ("rt_sigqueueinfo", "rt_tgsigqueueinfo", "pidfd_open", "pidfd_send_signal", "pidfd_getfd",
                 "memfd_create", "shmget", "shmat", "msgget", "semget", "setxattr", "utimensat", "kill", "tgkill",
                 "open", "openat", "socket", "clone", "fork", "execve", "ptrace", "ioctl", "prctl"):
        assert name not in child.SECCOMP_ALLOWED_X86_64


# ------------------------------------------------------------------------------------------------------------
# The guards do not get in the way of ordinary programs
# ------------------------------------------------------------------------------------------------------------
ORDINARY = """
import numpy as np
import functools, dataclasses, collections, typing, itertools, math, random
from dataclasses import dataclass, field
TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1

@dataclass(frozen=True, order=True)
class A:
    x: float
    y: int = 2
    z: list = field(default_factory=list)

@dataclass(slots=True)
class S:
    a: float = 0.0

class NT(typing.NamedTuple):
    u: float
    v: float = 1.0

@functools.total_ordering
class T:
    def __init__(self, v):
        self.v = v
    def __eq__(self, o):
        return self.v == o.v
    def __lt__(self, o):
        return self.v < o.v

class C:
    @functools.cached_property
    def big(self):
        return 3
    @property
    def p(self):
        return 1
    @staticmethod
    def s():
        return 2

@functools.lru_cache(maxsize=None)
def f(n):
    return n * 2

def deco(fn):
    @functools.wraps(fn)
    def inner(*a):
        return fn(*a)
    return inner

@deco
def g(x):
    return x + 1

P = collections.namedtuple("P", ["a", "b"])
Made = dataclasses.make_dataclass("Made", ["q", ("r", int, field(default=0))])

def heuristic(states, rng):
    a = A(1.0); b = A(2.0)
    assert a < b and dataclasses.asdict(a)["y"] == 2 and dataclasses.replace(a, x=3.0).x == 3.0
    assert S(1.0).a == 1.0 and NT(1.0).v == 1.0 and T(1) < T(2) and T(2) >= T(1)
    c = C(); assert c.big == 3 and c.p == 1 and C.s() == 2
    assert f(3) == 6 and g(1) == 2 and g.__name__ == "g" and P(1, 2).b == 2 and Made(1).r == 0
    d = collections.defaultdict(list); d["k"].append(1)
    cnt = collections.Counter("aab"); dq = collections.deque([1, 2]); od = collections.OrderedDict(a=1)
    assert type(a) is A and type(1) is int and isinstance(a, A) and type(A) is type
    assert typing.get_origin(typing.List[int]) is list and typing.get_args(typing.Dict[str, int]) == (str, int)
    assert typing.get_origin(typing.Type[int]) is type
    part = functools.partial(np.clip, a_min=-2, a_max=2)
    red = functools.reduce(lambda u, v: u + v, [1, 2, 3])
    print("{:.2f} {} {x}".format(1.234, "ok", x=3), "%d" % 4, f"{a.x:.1f}")
    n = states.shape[0]
    acts = part(rng.normal(size=(n, 1)))
    return {"good_states": states, "good_actions": acts, "good_q": np.ones(n) * red,
            "bad_states": states, "bad_actions": -acts, "bad_q": -np.ones(n)}
"""


def test_ordinary_uses_of_the_allowed_modules_still_work(markers):
    # dataclasses (frozen, order, slots, make_dataclass), typing.NamedTuple, namedtuple, total_ordering,
    # cached_property, lru_cache, wraps, partial, reduce, str.format with ordinary fields, type(x).
    out = run_program(ORDINARY, STATES, 0, LIMITS)
    assert np.all(out["good_q"] == 6.0)


def test_mirror_recreates_symbolic_links_and_binds_the_real_file(tmp_path):
    real = tmp_path / "a" / "real"
    real.mkdir(parents=True)
    (real / "python").write_text("")
    (tmp_path / "a" / "link").symlink_to("real")  # relative link to a folder
    (tmp_path / "b").symlink_to("a/../a/link")  # a chain through '..'
    ops: dict = {}
    sandbox._mirror(str(tmp_path / "b" / "python"), ops)
    assert ops[str(tmp_path / "b")] == ("--symlink", "a/../a/link", str(tmp_path / "b"))
    assert ops[str(tmp_path / "a" / "link")] == ("--symlink", "real", str(tmp_path / "a" / "link"))
    bound = [op for op in ops.values() if op[0] == "--ro-bind"]
    assert bound == [("--ro-bind", str(real / "python"), str(real / "python"))]
