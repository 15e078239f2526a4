"""The five-check contract of heuristic programs, and the template it is written from."""

from __future__ import annotations

import json
import re
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from qshaping.heuristics.contract import CHECK_NAMES, CheckResult, ContractReport, check_program
from qshaping.heuristics.heuristic_set import HeuristicSet
from qshaping.heuristics.sandbox import SandboxLimits
from qshaping.heuristics.template import DOC_PLACEHOLDERS, TEMPLATE, TEMPLATE_VERSION, render_template
from qshaping.tasks.base import Task

LIMITS = SandboxLimits(wall_seconds=8, cpu_seconds=4, memory_mb=400, max_output_mb=4, max_triples=5000)
STATES = np.random.default_rng(1).normal(size=(16, 3))
DOC = Path(__file__).resolve().parents[1] / "docs" / "heuristic-template.md"


@pytest.fixture(scope="module")
def task() -> Task:
    """Pendulum-v1 built by hand (float32 observations, torque in [-2, 2]); q_scale 100."""

    def make() -> gym.Env:
        env = gym.make("Pendulum-v1")
        return gym.wrappers.TransformObservation(
            env, lambda o: np.asarray(o, np.float32),
            gym.spaces.Box(-np.inf, np.inf, (3,), np.float32))

    return Task(id="Pendulum-v1", suite="gymnasium", maker=make, obs_dim=3, act_dim=1,
                obs_descriptions=("cos(theta)", "sin(theta)", "angular velocity"),
                act_descriptions=("torque in [-2, 2]",), summary="Swing the pendulum up and keep it upright.",
                config_source=lambda: "", success_key=None, default_steps=1000, q_scale=100.0,
                max_episode_steps=200)


GOOD = '''
"""Heuristic for Pendulum-v1. Provenance: unit test."""
import numpy as np

TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def controller(states):
    theta = np.arctan2(states[:, 1], states[:, 0])
    return np.clip(-(10.0 * theta + 2.0 * states[:, 2]), -2.0, 2.0)[:, None]


def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:
    """Good: a PD torque towards upright. Bad: the opposite torque."""
    a = controller(states)
    n = len(states)
    q = GOOD_Q
    return {
        "good_states": states, "good_actions": a, "good_q": q,
        "bad_states": states, "bad_actions": -a, "bad_q": BAD_Q,
    }
'''


def good(**replace: str) -> str:
    """The good program with textual replacements (``GOOD_Q``/``BAD_Q`` default to +-50)."""
    code = GOOD.replace("GOOD_Q", "np.full(n, 50.0)").replace("BAD_Q", "np.full(n, -50.0)")
    for old, new in replace.items():
        old = {"obs_dim": "OBS_DIM = 3", "task_line": 'TASK = "Pendulum-v1"', "good_q": "q = np.full(n, 50.0)",
               "bad_q": '"bad_q": np.full(n, -50.0)', "actions": '"good_actions": a'}.get(old, old)
        assert old in code, old
        code = code.replace(old, new)
    return textwrap.dedent(code).lstrip("\n")


def check(code: str, task: Task) -> ContractReport:
    return check_program(code, task, STATES, seed=0, limits=LIMITS)


def verdicts(report: ContractReport) -> dict[str, bool]:
    return {n: c.passed for n, c in report.checks.items()}


def only_failing(report: ContractReport, *names: str) -> None:
    """Assert that exactly ``names`` failed."""
    failing = {n for n, ok in verdicts(report).items() if not ok}
    assert failing == set(names), report.format()


# ------------------------------------------------------------------------------------------------------------
def test_good_program_passes_all_five_checks(task):
    report = check(good(), task)
    assert tuple(report.checks) == CHECK_NAMES
    assert report.passed, report.format()
    assert isinstance(report.heuristic_set, HeuristicSet)
    assert report.heuristic_set.n_good == 16 and report.heuristic_set.n_bad == 16
    assert report.heuristic_set.provenance["template_version"] == TEMPLATE_VERSION
    assert all(isinstance(c, CheckResult) and c.message for c in report.checks.values())


def test_report_format_and_dict(task):
    report = check(good(obs_dim="OBS_DIM = 4"), task)
    text = report.format()
    lines = text.splitlines()
    assert lines[0].startswith("Heuristic program check for Pendulum-v1: FAIL (4/5 checks passed)")
    for name in CHECK_NAMES:
        assert any(re.match(rf"\s+(PASS|FAIL)\s+{name}\s", line) for line in lines), name
    assert re.search(r"FAIL\s+correct_dims", text)
    data = json.loads(json.dumps(report.to_dict()))
    assert data["passed"] is False and data["checks"]["correct_dims"]["passed"] is False
    assert set(data["checks"]) == set(CHECK_NAMES)


def test_ellipsis_body_fails_completeness(task):
    code = good().split("def heuristic")[0] + 'def heuristic(states, rng):\n    """Return triples."""\n    ...\n'
    report = check(code, task)
    assert not report.checks["completeness"].passed
    assert "stub body" in report.checks["completeness"].message
    assert not report.passed and report.heuristic_set is None


def test_todo_fails_completeness_only(task):
    report = check(good(**{"    n = len(states)": "    n = len(states)  # TODO: better gains"}), task)
    only_failing(report, "completeness")
    assert "TODO" in report.checks["completeness"].message


def test_pass_stub_helper_fails_completeness(task):
    report = check(good(**{"def controller(states):": "def later(x):\n    pass\n\n\ndef controller(states):"}), task)
    only_failing(report, "completeness")


def test_wrong_obs_dim_fails_dims(task):
    report = check(good(obs_dim="OBS_DIM = 4"), task)
    only_failing(report, "correct_dims")
    assert "OBS_DIM = 4" in report.checks["correct_dims"].message


def test_wrong_action_shape_fails_dims(task):
    report = check(good(actions='"good_actions": np.hstack([a, a])'), task)
    only_failing(report, "correct_dims")
    assert "good_actions has shape (16, 2)" in report.checks["correct_dims"].message
    assert report.heuristic_set is None


def test_actions_out_of_bounds_fail_dims(task):
    report = check(good(actions='"good_actions": a * 10 + 5'), task)
    only_failing(report, "correct_dims")
    assert "outside the action bounds" in report.checks["correct_dims"].message


def test_positive_bad_q_fails_q_values(task):
    report = check(good(bad_q='"bad_q": np.full(n, 3.0)'), task)
    only_failing(report, "correct_q_values")
    assert "bad_q are > 0" in report.checks["correct_q_values"].message
    assert report.heuristic_set is None


def test_nonpositive_good_q_fails_q_values(task):
    report = check(good(good_q="q = np.zeros(n)"), task)
    only_failing(report, "correct_q_values")


def test_huge_q_fails_q_values_but_still_validates(task):
    report = check(good(good_q="q = np.full(n, 5000.0)"), task)
    only_failing(report, "correct_q_values")
    assert "10 * q_scale = 1000" in report.checks["correct_q_values"].message
    assert report.heuristic_set is not None and not report.passed


def test_nan_q_fails_q_values_only(task):
    report = check(good(good_q="q = np.full(n, np.nan)"), task)
    only_failing(report, "correct_q_values")
    assert "NaN" in report.checks["correct_q_values"].message


def test_no_good_triples_fails_q_values(task):
    code = good(**{'"good_states": states, "good_actions": a, "good_q": q,':
                   '"good_states": states[:0], "good_actions": a[:0], "good_q": q[:0],'})
    report = check(code, task)
    only_failing(report, "correct_q_values")
    assert "no good triples" in report.checks["correct_q_values"].message


def test_wrong_task_fails_template(task):
    report = check(good(task_line='TASK = "Hopper-v5"'), task)
    only_failing(report, "template_adherence")
    assert "'Hopper-v5'" in report.checks["template_adherence"].message


def test_missing_constants_fail_template_completeness_and_dims(task):
    report = check(good(obs_dim=""), task)
    only_failing(report, "template_adherence", "completeness", "correct_dims")


def test_wrong_keys_fail_template(task):
    report = check(good(**{'"bad_q": np.full(n, -50.0)': '"bad_qs": np.full(n, -50.0)'}), task)
    assert not report.checks["template_adherence"].passed
    assert "bad_q" in report.checks["template_adherence"].message
    assert report.checks["bug_free"].passed  # it ran; the malformed return is the template's failure
    assert "could not be decided" in report.checks["correct_q_values"].message


def test_wrong_signature_fails_template_and_bug_free(task):
    report = check(good(**{"def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:":
                           "def heuristic(states):"}), task)
    only_failing(report, "template_adherence", "bug_free", "correct_q_values", "correct_dims")
    assert "runtime_error" in report.checks["bug_free"].message


def test_computed_constants_are_read_from_the_run(task):
    report = check(good(obs_dim="OBS_DIM = 1 + 2"), task)
    assert report.passed, report.format()


def test_forbidden_import_fails_bug_free_and_output_checks(task):
    report = check(good(**{"import numpy as np": "import numpy as np\nimport os"}), task)
    only_failing(report, "bug_free", "correct_q_values", "correct_dims")
    assert "forbidden_import" in report.checks["bug_free"].message
    assert "could not be decided" in report.checks["correct_q_values"].message
    assert "static part: OBS_DIM = 3 and ACT_DIM = 1 match" in report.checks["correct_dims"].message


def test_timeout_fails_bug_free(task):
    limits = SandboxLimits(wall_seconds=1.5, cpu_seconds=10, memory_mb=400)
    code = good(**{"    a = controller(states)": "    while True:\n        pass\n    a = controller(states)"})
    report = check_program(code, task, STATES, 0, limits)
    only_failing(report, "bug_free", "correct_q_values", "correct_dims")
    assert report.checks["bug_free"].message.startswith("timeout:")
    assert report.sandbox_reason == "timeout"


def test_syntax_error_fails_everything(task):
    report = check(good(**{"def controller(states):": "def controller(states)"}), task)
    assert not any(verdicts(report).values())
    assert "syntax_error" in report.checks["bug_free"].message
    assert "could not be analysed" in report.checks["completeness"].message


def test_check_program_survives_hostile_code(task):
    code = good(**{"    a = controller(states)": "    x = [0] * 10**10\n    a = controller(states)"})
    report = check(code, task)
    assert report.checks["bug_free"].message.startswith("memory_limit:")


def test_unfilled_template_fails_completeness(task):
    report = check(render_template(task), task)
    assert not report.passed
    message = report.checks["completeness"].message
    assert "stub body" in message and "<who or what" in message


# ------------------------------------------------------------------------------------------------------------
# The template
# ------------------------------------------------------------------------------------------------------------
def test_template_matches_the_doc():
    text = DOC.read_text()
    block = re.search(r"```python\n(.*?)```", text, re.DOTALL).group(1)
    assert block == TEMPLATE.format(**DOC_PLACEHOLDERS)


def test_render_template(task):
    code = render_template(task)
    assert 'TASK = "Pendulum-v1"' in code and "OBS_DIM = 3 " in code and "ACT_DIM = 1 " in code
    assert "def heuristic(states: np.ndarray, rng: np.random.Generator) -> dict:" in code
    compile(code, "<template>", "exec")
    assert TEMPLATE_VERSION == "v1"


def test_render_template_refuses_odd_ids(task):
    from dataclasses import replace
    with pytest.raises(ValueError):
        render_template(replace(task, id='bad"id'))
