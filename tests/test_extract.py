"""Pulling the program out of real-looking LLM replies."""

from __future__ import annotations

import pytest

from qshaping.heuristics.extract import NoCodeError, extract_code

PROGRAM = '''import numpy as np

TASK = "Pendulum-v1"
OBS_DIM = 3
ACT_DIM = 1


def heuristic(states, rng):
    """Good and bad triples."""
    n = len(states)
    return {"good_states": states, "good_actions": np.zeros((n, 1)), "good_q": np.ones(n),
            "bad_states": states, "bad_actions": np.ones((n, 1)), "bad_q": -np.ones(n)}
'''
FENCE = "`" * 3


def fenced(code: str, lang: str = "python", fence: str = FENCE) -> str:
    return f"{fence}{lang}\n{code}{fence}\n"


def test_prose_around_a_python_block():
    reply = "Sure! Here is a heuristic for the pendulum.\n\n" + fenced(PROGRAM) + "\nIt pumps energy first."
    assert extract_code(reply) == PROGRAM


@pytest.mark.parametrize("lang", ["python", "py", "Python", "python3", ""])
def test_language_tags(lang):
    assert extract_code("Here:\n" + fenced(PROGRAM, lang)) == PROGRAM


def test_tilde_fence():
    assert extract_code("Program:\n" + fenced(PROGRAM, "python", "~~~")) == PROGRAM


def test_longer_fence_containing_a_shorter_one():
    code = PROGRAM + '\nEXAMPLE = """\n```\nnot a fence end\n```\n"""\n'
    assert extract_code(fenced(code, "python", "````")) == code


def test_several_blocks_choose_the_one_defining_heuristic():
    reply = ("First the helper idea:\n" + fenced("def helper(x):\n    return 2 * x\n") +
             "Now the program:\n" + fenced(PROGRAM) +
             "Usage:\n" + fenced("out = heuristic(states, rng)\nprint(out)\n") +
             "Output:\n" + fenced("{'good_q': ...}\n", "text"))
    assert extract_code(reply) == PROGRAM


def test_several_heuristic_blocks_choose_the_last():
    draft = PROGRAM.replace("np.ones(n)", "np.ones(n) * 2", 1)
    reply = "Draft:\n" + fenced(draft) + "\nOn second thought, fixed version:\n" + fenced(PROGRAM)
    assert extract_code(reply) == PROGRAM


def test_without_heuristic_the_last_python_block_wins():
    reply = fenced("print('hi')\n", "bash") + fenced("x = 1\n") + fenced("y = 2\n", "py") + fenced("{}\n", "json")
    assert extract_code(reply) == "y = 2\n"


def test_think_section_is_dropped():
    draft = "def heuristic(states, rng):\n    return None  # draft\n"
    reply = f"<think>\nLet me plan.\n{fenced(draft)}Hmm, better:\n</think>\n\nFinal answer:\n" + fenced(PROGRAM)
    assert extract_code(reply) == PROGRAM


def test_thinking_variants_and_missing_opening_tag():
    draft = "def heuristic(states, rng):\n    pass\n"
    assert extract_code(f"<thinking>{fenced(draft)}</thinking>" + fenced(PROGRAM)) == PROGRAM
    assert extract_code(f"<reasoning type='x'>{fenced(draft)}</reasoning>\n" + fenced(PROGRAM)) == PROGRAM
    # The opening tag was part of the prompt template: everything before </think> is reasoning.
    assert extract_code(f"planning...\n{fenced(draft)}</think>\n" + fenced(PROGRAM)) == PROGRAM


def test_harmony_final_channel():
    reply = ("<|channel|>analysis<|message|>We need a controller." + fenced("def heuristic(s, r):\n    pass\n") +
             "<|end|><|start|>assistant<|channel|>final<|message|>Here it is:\n" + fenced(PROGRAM) + "<|return|>")
    assert extract_code(reply) == PROGRAM


def test_unclosed_think_only_is_no_code():
    with pytest.raises(NoCodeError, match="reasoning"):
        extract_code("<think>I will write " + fenced(PROGRAM) + " but I ran out of tokens")


def test_bare_code_reply():
    assert extract_code(PROGRAM) == PROGRAM
    assert extract_code("\n\n" + PROGRAM + "\n\n") == PROGRAM


def test_bare_code_with_prose_around_it():
    reply = "Here is my solution:\n\n" + PROGRAM + "\nThis keeps the pendulum upright. Hope it helps!\n"
    assert extract_code(reply) == PROGRAM


def test_bare_code_with_a_markdown_heading_first():
    reply = "# Approach\nUse a PD controller.\n\n" + PROGRAM
    assert extract_code(reply) == PROGRAM


def test_unclosed_fence_runs_to_the_end():
    assert extract_code("Here:\n" + FENCE + "python\n" + PROGRAM) == PROGRAM


def test_broken_code_is_still_handed_on():
    broken = PROGRAM.replace("def heuristic(states, rng):", "def heuristic(states, rng)")
    assert extract_code("Program:\n" + broken) == broken
    assert extract_code(fenced(broken)) == broken


def test_windows_line_endings_and_indented_blocks():
    reply = "Answer:\r\n" + fenced(PROGRAM).replace("\n", "\r\n")
    assert extract_code(reply) == PROGRAM
    indented = "1. The program:\n\n" + "".join("   " + line + "\n" if line else "\n"
                                                for line in fenced(PROGRAM).splitlines())
    assert extract_code(indented) == PROGRAM


@pytest.mark.parametrize("reply", [
    "I'm sorry, but I can't help with that.",
    "Sure",
    "The heuristic should apply torque against the angle.\nUse a PD law: u = -k theta.",
    "",
    "   \n\n",
    "<think>only thinking</think>",
])
def test_prose_only_raises(reply):
    with pytest.raises(NoCodeError):
        extract_code(reply)


def test_no_code_error_is_a_value_error_with_a_clear_message():
    with pytest.raises(ValueError, match="no code found"):
        extract_code("Just prose here.")
