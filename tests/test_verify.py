"""Rapid verification and the refinement loop, with the library heuristic and a scripted provider."""

from __future__ import annotations

from qshaping.heuristics.library import library_path
from qshaping.heuristics.providers.base import Generation, Provider
from qshaping.verify import refine, verify

FAST = dict(explore_steps=1000, episodes=3, hidden=(64, 64), shaping={"q_steps": 400, "policy_steps": 400,
                                                                     "n_states": 500})


def test_verify_sees_the_library_heuristic_help_at_once_and_the_trust_check_keeps_it():
    code = library_path("MountainCarContinuous-v0").read_text()
    v = verify("MountainCarContinuous-v0", code, **FAST)
    assert v.helps and v.after_return > 50 > v.before_return, v.format()
    assert v.trusted is True and "the trust check keeps it" in v.format()


class Scripted(Provider):
    """Answers with a broken program first, then the library program; records the feedback it saw."""

    spec, model, accepts_feedback = "scripted", "scripted", True

    def __init__(self, replies):
        self.replies, self.seen = list(replies), []

    def generate(self, prompt, n=1, *, feedback=None, first_index=0, attempt=0):
        self.seen.append(list(feedback or []))
        reply = self.replies[min(attempt, len(self.replies) - 1)]
        return [Generation(code=reply, reply=f"```python\n{reply}\n```", provider=self.spec, attempt=attempt)]


def test_refine_feeds_back_the_contract_and_keeps_the_best():
    good = library_path("MountainCarContinuous-v0").read_text()
    broken = good.replace("OBS_DIM = 2", "OBS_DIM = 3")
    p = Scripted([broken, good])
    best, history = refine(p, "MountainCarContinuous-v0", rounds=2, **FAST)
    assert best == good
    assert history[0].verdict is None and history[1].verdict is not None
    assert "correct_dims" in p.seen[1][-1]["content"]  # round 2 was told what failed
