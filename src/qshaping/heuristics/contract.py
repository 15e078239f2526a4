"""The five quality checks of a heuristic program (like stable-baselines3's ``check_env``, for programs).

:func:`check_program` decides, for one program and one task, the paper's five checks (the rules of
``docs/heuristic-template.md``):

``template_adherence``  static: module-level ``TASK`` (the task's id), ``OBS_DIM``, ``ACT_DIM`` and a plain
                        function ``heuristic`` callable as ``heuristic(states, rng)``; plus the returned dict
                        has exactly the six keys (from the run, or from a literal ``return {...}`` /
                        ``return dict(...)`` when it did not run).
``correct_q_values``    from the output: every Q finite, good > 0, bad <= 0, |Q| <= 10 * task.q_scale, at
                        least one good triple.
``correct_dims``        static ``OBS_DIM``/``ACT_DIM`` equal the task's sizes, and from the output: every array
                        has its shape, lengths agree, states and actions finite, actions inside the task's
                        native bounds.
``completeness``        static: no ``...`` statements or stub bodies (``pass``, ``...``,
                        ``raise NotImplementedError``), no TODO/FIXME/placeholder text, all parts present.
``bug_free``            the program passed the sandbox's static check and ran to completion within its limits
                        (a run that finished but returned a malformed value still counts as bug-free; that
                        is a template failure).

Output-dependent checks fail with "could not be decided" when the program did not run.
"""

from __future__ import annotations

import ast
import hashlib
import re
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from qshaping.heuristics.heuristic_set import ARRAY_KEYS, HeuristicSet, HeuristicSetError
from qshaping.heuristics.sandbox import (SandboxError, SandboxLimits, _execute, _Outcome, _parse, _validate_states,
                                        isolation_record)
from qshaping.heuristics.template import TEMPLATE_VERSION

__all__ = ["CHECK_NAMES", "CheckResult", "ContractReport", "check_program"]

CHECK_NAMES = ("template_adherence", "correct_q_values", "correct_dims", "completeness", "bug_free")
#: Q values may be at most this many times the task's q_scale in magnitude.
Q_SCALE_FACTOR = 10.0
#: Tolerance on action bounds (as in :meth:`HeuristicSet.from_arrays`).
BOUND_TOL = 1e-6

_PLACEHOLDER = re.compile(
    r"\bTODO\b|\bFIXME\b|\bXXX\b|\bTBD\b|<TASK>|<n>|<m>|<who or what|your code here|fill (?:this )?in\b|"
    r"implement (?:this|me)\b|\bplaceholder\b", re.IGNORECASE)


@dataclass(frozen=True)
class CheckResult:
    """The verdict of one check."""

    name: str
    passed: bool
    message: str


@dataclass
class ContractReport:
    """All five verdicts for one program and task.

    ``heuristic_set`` is the validated set whenever the program ran and its arrays passed
    :meth:`HeuristicSet.from_arrays`; it can exist while ``passed`` is False (for example when Q magnitudes
    exceed 10 * q_scale), so use it only when ``passed`` is True.
    """

    checks: dict[str, CheckResult]
    passed: bool
    heuristic_set: Optional[HeuristicSet] = None
    task_id: str = ""
    sandbox_reason: Optional[str] = None
    wall_seconds: Optional[float] = None
    isolation: Optional[dict[str, Any]] = None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able summary (no arrays)."""
        hs = self.heuristic_set
        return {
            "task": self.task_id,
            "passed": bool(self.passed),
            "checks": {n: {"passed": bool(c.passed), "message": c.message} for n, c in self.checks.items()},
            "sandbox_reason": self.sandbox_reason,
            "n_good": hs.n_good if hs is not None else None,
            "n_bad": hs.n_bad if hs is not None else None,
            "wall_seconds": None if self.wall_seconds is None else round(float(self.wall_seconds), 3),
            "template_version": TEMPLATE_VERSION,
            "isolation": self.isolation,
        }

    def format(self) -> str:
        """A readable report: a header, then one line per check with PASS/FAIL and its message."""
        n_pass = sum(c.passed for c in self.checks.values())
        head = f"Heuristic program check for {self.task_id or '?'}: {'PASS' if self.passed else 'FAIL'} " \
               f"({n_pass}/{len(self.checks)} checks passed)"
        width = max(len(n) for n in self.checks) if self.checks else 0
        lines = [head]
        for name, c in self.checks.items():
            msg_lines = c.message.splitlines() or [""]
            lines.append(f"  {'PASS' if c.passed else 'FAIL'}  {name:<{width}}  {msg_lines[0]}")
            lines += [" " * (10 + width) + extra for extra in msg_lines[1:]]
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------
# Static analysis helpers
# ----------------------------------------------------------------------------------------------------------
def _module_assignments(tree: ast.Module) -> dict[str, ast.AST]:
    """Top-level ``NAME = value`` / ``NAME: T = value`` assignments (the last one wins)."""
    out: dict[str, ast.AST] = {}
    for node in tree.body:
        if isinstance(node, ast.Assign):
            for target in node.targets:
                if isinstance(target, ast.Name):
                    out[target.id] = node.value
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value is not None:
            out[node.target.id] = node.value
    return out


def _literal(node: Optional[ast.AST]) -> Any:
    if node is None:
        return None
    try:
        return ast.literal_eval(node)
    except (ValueError, TypeError, SyntaxError, RecursionError, MemoryError):
        return None


def _heuristic_def(tree: ast.Module) -> Optional[ast.AST]:
    found = None
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == "heuristic":
            found = node
    return found


def _signature_problem(fn: ast.AST) -> Optional[str]:
    if isinstance(fn, ast.AsyncFunctionDef):
        return "heuristic must be a plain function, not async"
    args = fn.args
    positional = len(args.posonlyargs) + len(args.args)
    required = positional - len(args.defaults)
    if required > 2 or (positional < 2 and args.vararg is None):
        return f"heuristic takes {positional} positional parameter(s) ({required} required); it must be callable " \
               "as heuristic(states, rng)"
    kw_required = [a.arg for a, d in zip(args.kwonlyargs, args.kw_defaults) if d is None]
    if kw_required:
        return f"heuristic has required keyword-only parameter(s) {', '.join(kw_required)}"
    return None


def _own_returns(fn: ast.AST) -> list[ast.Return]:
    """Return statements of ``fn`` itself (not of nested functions, lambdas or classes), in source order.

    Iterative (an explicit stack), so an expression of any depth cannot overflow the recursion limit."""
    found: list[ast.Return] = []
    stack = list(reversed(list(ast.iter_child_nodes(fn))))
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
            continue
        if isinstance(node, ast.Return):
            found.append(node)
        stack.extend(reversed(list(ast.iter_child_nodes(node))))
    return found


def _literal_keys(node: Optional[ast.AST]) -> Optional[set[str]]:
    """Keys of ``{...}`` with constant string keys or of ``dict(k=...)``; None when not literal."""
    if isinstance(node, ast.Dict) and all(isinstance(k, ast.Constant) and isinstance(k.value, str) for k in node.keys):
        return {k.value for k in node.keys}  # type: ignore[union-attr]
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args \
            and all(kw.arg is not None for kw in node.keywords):
        return {kw.arg for kw in node.keywords}  # type: ignore[misc]
    return None


def _key_problem(keys: set[str] | list[str]) -> Optional[str]:
    keys = set(keys)
    missing = [k for k in ARRAY_KEYS if k not in keys]
    extra = sorted(keys - set(ARRAY_KEYS))
    parts = []
    if missing:
        parts.append("missing " + ", ".join(missing))
    if extra:
        parts.append("unexpected " + ", ".join(extra[:10]))
    return "; ".join(parts) or None


def _is_stub(body: list[ast.stmt]) -> bool:
    """A body that is only a docstring, ``pass``, ``...`` or ``raise NotImplementedError``."""
    rest = body
    if rest and isinstance(rest[0], ast.Expr) and isinstance(rest[0].value, ast.Constant) \
            and isinstance(rest[0].value.value, str):
        rest = rest[1:]
    if not rest:
        return True
    for stmt in rest:
        if isinstance(stmt, ast.Pass):
            continue
        if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and stmt.value.value is Ellipsis:
            continue
        if isinstance(stmt, ast.Raise) and stmt.exc is not None:
            exc = stmt.exc.func if isinstance(stmt.exc, ast.Call) else stmt.exc
            if isinstance(exc, ast.Name) and exc.id == "NotImplementedError":
                continue
        return False
    return True


# ----------------------------------------------------------------------------------------------------------
# The five checks
# ----------------------------------------------------------------------------------------------------------
def _not_run(outcome: _Outcome) -> str:
    err = outcome.error
    reason = err.reason if err is not None else "unknown"
    if reason == "bad_return":
        return "could not be decided: the program returned no valid arrays (bad_return)"
    return f"could not be decided: the program did not run to completion ({reason})"


def _check_template(tree: Optional[ast.Module], parse_error: Optional[SandboxError], task: Any,
                    outcome: _Outcome) -> CheckResult:
    name = "template_adherence"
    if tree is None:
        return CheckResult(name, False, f"the program could not be analysed: {parse_error}")
    problems: list[str] = []
    consts = _module_assignments(tree)
    for const in ("TASK", "OBS_DIM", "ACT_DIM"):
        if const not in consts:
            problems.append(f"no module-level constant {const}")
    if "TASK" in consts:
        task_value = _literal(consts["TASK"])
        if task_value is None:
            task_value = outcome.constants.get("TASK")
        if not isinstance(task_value, str):
            problems.append("TASK is not a string")
        elif task_value != task.id:
            problems.append(f"TASK is {task_value!r} but the program is checked for {task.id!r}")
    fn = _heuristic_def(tree)
    keys_note = ""
    if fn is None:
        problems.append("no module-level function heuristic(states, rng)")
    else:
        sig = _signature_problem(fn)
        if sig:
            problems.append(sig)
        returns = [r for r in _own_returns(fn) if r.value is not None]
        if not returns:
            problems.append("heuristic() has no return statement with a value")
        elif outcome.returned_keys is not None:
            kp = _key_problem(outcome.returned_keys)
            if kp:
                problems.append(f"the returned dict has the wrong keys: {kp}")
        elif outcome.error is not None and outcome.error.reason == "bad_return":
            problems.append(f"the return value is not a dict of the six arrays: {outcome.error.message}")
        elif outcome.arrays is None:
            literal = [_literal_keys(r.value) for r in returns]
            if all(k is not None for k in literal):
                bad = [kp for kp in (_key_problem(k) for k in literal if k is not None) if kp]
                if bad:
                    problems.append(f"a return statement has the wrong keys: {bad[0]}")
            else:
                keys_note = f"; returned keys not checked: {_not_run(outcome)[len('could not be decided: '):]}"
    if problems:
        return CheckResult(name, False, "; ".join(problems))
    return CheckResult(name, True, f"TASK = {task.id!r}, OBS_DIM, ACT_DIM and heuristic(states, rng) present; "
                                   f"returns the six keys{keys_note}")


def _check_q(outcome: _Outcome, task: Any) -> CheckResult:
    name = "correct_q_values"
    if outcome.arrays is None:
        return CheckResult(name, False, _not_run(outcome))
    good = np.asarray(outcome.arrays["good_q"], dtype=np.float64).reshape(-1)
    bad = np.asarray(outcome.arrays["bad_q"], dtype=np.float64).reshape(-1)
    bound = Q_SCALE_FACTOR * float(task.q_scale)
    problems: list[str] = []
    for label, q in (("good_q", good), ("bad_q", bad)):
        n_nonfinite = int(np.sum(~np.isfinite(q)))
        if n_nonfinite:
            problems.append(f"{n_nonfinite} {label} value(s) are NaN or inf")
    if good.size == 0:
        problems.append("no good triples (at least one is required)")
    fg, fb = good[np.isfinite(good)], bad[np.isfinite(bad)]
    if np.any(fg <= 0):
        problems.append(f"{int(np.sum(fg <= 0))} of {good.size} good_q are <= 0 (min {fg.min():.4g})")
    if np.any(fb > 0):
        problems.append(f"{int(np.sum(fb > 0))} of {bad.size} bad_q are > 0 (max {fb.max():.4g})")
    allq = np.concatenate([fg, fb])
    if allq.size and np.max(np.abs(allq)) > bound:
        problems.append(f"{int(np.sum(np.abs(allq) > bound))} Q value(s) exceed |Q| <= 10 * q_scale = {bound:.4g} "
                        f"(max |Q| {np.max(np.abs(allq)):.4g})")
    if problems:
        return CheckResult(name, False, "; ".join(problems))
    rng_good = f"in [{fg.min():.4g}, {fg.max():.4g}]"
    rng_bad = f"in [{fb.min():.4g}, {fb.max():.4g}]" if fb.size else "(none)"
    return CheckResult(name, True, f"{good.size} good Q {rng_good} > 0, {bad.size} bad Q {rng_bad} <= 0, all finite "
                                   f"and within 10 * q_scale = {bound:.4g}")


def _check_dims(tree: Optional[ast.Module], task: Any, outcome: _Outcome, low: np.ndarray,
                high: np.ndarray) -> CheckResult:
    name = "correct_dims"
    static_problems: list[str] = []
    consts = _module_assignments(tree) if tree is not None else {}
    for const, want in (("OBS_DIM", int(task.obs_dim)), ("ACT_DIM", int(task.act_dim))):
        value = _literal(consts.get(const))
        if value is None:
            value = outcome.constants.get(const)
        if const not in consts and value is None:
            static_problems.append(f"{const} is not defined")
        elif type(value) is not int:
            static_problems.append(f"{const} is not an integer literal")
        elif value != want:
            static_problems.append(f"{const} = {value} but the task's size is {want}")
    static_msg = "; ".join(static_problems) if static_problems else \
        f"OBS_DIM = {task.obs_dim} and ACT_DIM = {task.act_dim} match the task"
    if outcome.arrays is None:
        return CheckResult(name, False, f"{_not_run(outcome)}; static part: {static_msg}")
    problems = list(static_problems)
    a = outcome.arrays
    for kind in ("good", "bad"):
        s, act, q = a[f"{kind}_states"], a[f"{kind}_actions"], a[f"{kind}_q"]
        if s.ndim != 2 or s.shape[1] != task.obs_dim:
            problems.append(f"{kind}_states has shape {s.shape}, expected (N, {task.obs_dim})")
        if act.ndim != 2 or act.shape[1] != task.act_dim:
            problems.append(f"{kind}_actions has shape {act.shape}, expected (N, {task.act_dim})")
        if not (q.ndim == 1 or (q.ndim == 2 and q.shape[1] == 1)):
            problems.append(f"{kind}_q has shape {q.shape}, expected (N,)")
        lengths = {int(x.shape[0]) if x.ndim else None for x in (s, act, q)}
        if len(lengths) != 1:
            problems.append(f"{kind} arrays disagree in length: states {s.shape}, actions {act.shape}, q {q.shape}")
        if not np.all(np.isfinite(s)):
            problems.append(f"{kind}_states contain NaN or inf")
        if not np.all(np.isfinite(act)):
            problems.append(f"{kind}_actions contain NaN or inf")
        elif act.ndim == 2 and act.shape[1] == task.act_dim and act.size:
            out = (act < low - BOUND_TOL) | (act > high + BOUND_TOL)
            if np.any(out):
                problems.append(f"{int(np.any(out, axis=1).sum())} {kind}_actions lie outside the action bounds "
                                f"[{np.round(low, 4).tolist()}, {np.round(high, 4).tolist()}] (range "
                                f"[{act.min():.4g}, {act.max():.4g}])")
    if problems:
        return CheckResult(name, False, "; ".join(problems))
    return CheckResult(name, True, f"{static_msg}; all six arrays have the right shapes and every action lies "
                                   "inside the task's bounds")


def _check_completeness(tree: Optional[ast.Module], parse_error: Optional[SandboxError], code: str) -> CheckResult:
    name = "completeness"
    if tree is None:
        return CheckResult(name, False, f"the program could not be analysed: {parse_error}")
    problems: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and _is_stub(node.body):
            kind = "class" if isinstance(node, ast.ClassDef) else "function"
            problems.append(f"{kind} {node.name} (line {node.lineno}) has a stub body")
        elif isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and node.value.value is Ellipsis:
            problems.append(f"'...' placeholder statement at line {node.lineno}")
    for lineno, line in enumerate(code.splitlines(), start=1):
        m = _PLACEHOLDER.search(line)
        if m:
            problems.append(f"placeholder text {m.group(0)!r} at line {lineno}")
    consts = _module_assignments(tree)
    missing = [c for c in ("TASK", "OBS_DIM", "ACT_DIM") if c not in consts]
    if _heuristic_def(tree) is None:
        missing.append("heuristic()")
    if missing:
        problems.append("missing part(s): " + ", ".join(missing))
    # One entry per line is enough.
    unique = list(dict.fromkeys(problems))
    if unique:
        shown = unique[:8] + ([f"... and {len(unique) - 8} more"] if len(unique) > 8 else [])
        return CheckResult(name, False, "; ".join(shown))
    return CheckResult(name, True, "no stubs, '...' or placeholder text; all parts present")


def _check_bug_free(outcome: _Outcome) -> CheckResult:
    name = "bug_free"
    err = outcome.error
    if err is None or err.reason == "bad_return":
        note = "; but its return value is malformed (see template_adherence)" if err is not None else ""
        return CheckResult(name, True, f"ran to completion in the sandbox in {outcome.wall_seconds:.2f} s "
                                       f"({outcome.cpu_seconds:.2f} s CPU) within its limits{note}")
    return CheckResult(name, False, f"{err.reason}: {err.message}")


def check_program(code: str, task: Any, states: np.ndarray, seed: int = 0,
                  limits: SandboxLimits = SandboxLimits()) -> ContractReport:
    """Decide the five checks for ``code`` on ``task`` (running it once in the sandbox with ``states``).

    Never raises for anything the program does (a forged or malformed report from the sandbox is a failed
    ``bug_free`` check with reason ``internal_error``); ``ValueError`` only for a non-2-D ``states``. The
    report and the heuristic set's provenance record the isolation in force (``isolation``).
    """
    states = _validate_states(states)
    low, high = (np.asarray(b, dtype=np.float64) for b in task.action_bounds())
    tree: Optional[ast.Module] = None
    parse_error: Optional[SandboxError] = None
    try:
        tree = _parse(code)
    except SandboxError as e:
        parse_error = e
    if tree is not None:
        outcome = _execute(code, states, seed, limits, reject_non_finite=False)
    else:
        outcome = _Outcome(error=parse_error)
    checks = {
        "template_adherence": _check_template(tree, parse_error, task, outcome),
        "correct_q_values": _check_q(outcome, task),
        "correct_dims": _check_dims(tree, task, outcome, low, high),
        "completeness": _check_completeness(tree, parse_error, code),
        "bug_free": _check_bug_free(outcome),
    }
    heuristic_set = None
    if outcome.arrays is not None:
        provenance = {"kind": "heuristic_program", "task": task.id, "seed": int(seed),
                      "code_sha256": hashlib.sha256(code.encode("utf-8")).hexdigest(),
                      "template_version": TEMPLATE_VERSION, "n_states": int(np.asarray(states).shape[0]),
                      "isolation": isolation_record()}
        try:
            heuristic_set = HeuristicSet.from_arrays(outcome.arrays, task.obs_dim, task.act_dim, low, high,
                                                     provenance=provenance, bound_tol=BOUND_TOL)
        except HeuristicSetError:
            heuristic_set = None
    passed = all(c.passed for c in checks.values()) and heuristic_set is not None
    return ContractReport(checks=checks, passed=passed, heuristic_set=heuristic_set, task_id=str(task.id),
                          sandbox_reason=outcome.error.reason if outcome.error is not None else None,
                          wall_seconds=outcome.wall_seconds if tree is not None else None,
                          isolation=isolation_record())
