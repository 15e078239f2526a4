"""The guard cases: short, tiny-network runs of the shipped defaults, for the bit-for-bit guard test.

``python tests/guard_cases.py OUT.json`` runs every case with the ``qshaping`` that is importable and writes
each case's metrics rows and event log. ``tests/test_guard.py`` compares the current code's output with the
output of the same file at the guard commit (``GUARD_COMMIT`` there), run on the same host against that
commit's ``src/``: the refactoring of the main path must not change a number.

The cases (tiny 16-16 networks, short budgets; every other value is the shipped default of its method):
  td3-pendulum        TD3, population 2
  qs-pendulum         Q-shaping, classic defaults (trust check, hold, anneal), population 3 with selection
  qs-mountaincar      Q-shaping, classic defaults, population 2
  qs-door-close       Q-shaping, the MetaWorld recipe and backbone (4 phases, no Eq. 1, gated anchor)
  qs-pendulum-flip    Q-shaping with a flipped program (the trust check drops it: actor reset, fresh Adam)
  qs-pendulum-resume  qs-pendulum killed in the hold (between checkpoints) and resumed
Only the timing fields are scaled down (when to shape, hold and anneal lengths; gradient steps) and the networks
(16-16; 64-64 and the default gradient steps in qs-pendulum, whose shaped actors then pass the trust check).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import torch

torch.set_num_threads(1)

from conftest import crash_training  # noqa: E402  (tests/ is this script's folder)
from qshaping import cli  # noqa: E402
from qshaping.methods import event_log, hooks_for, open_run  # noqa: E402
from qshaping.run import Trainer, read_metrics  # noqa: E402

TINY = ["--hidden", "16", "16", "--batch-size", "32", "--eval-episodes", "2", "--no-progress"]
# Time-like fields scaled to a few thousand steps (the defaults are 5,000 / 5,000 / 10,000 / 1,000)
SHORT = ["--q-steps", "100", "--policy-steps", "100"]

CASES: dict[str, list[str]] = {
    "td3-pendulum": ["--task", "Pendulum-v1", "--method", "td3", "--population", "2", "--steps", "600",
                     "--learning-starts", "100", "--eval-every", "200", "--checkpoint-every", "200"],
    "qs-pendulum": ["--task", "Pendulum-v1", "--method", "qshaping", "--population", "3", "--keep", "2",
                    "--select-at", "1400", "--steps", "1600", "--learning-starts", "400", "--shape-at", "400",
                    "--actor-hold", "600", "--anneal-steps", "800", "--eval-every", "200",
                    "--checkpoint-every", "200", "--hidden", "64", "64"],
    "qs-mountaincar": ["--task", "MountainCarContinuous-v0", "--method", "qshaping", "--population", "2",
                       "--no-selection", "--steps", "6000", "--learning-starts", "2000", "--shape-at", "2000",
                       "--actor-hold", "3000", "--anneal-steps", "2000", "--eval-every", "2000", *SHORT],
    "qs-door-close": ["--task", "door-close", "--method", "qshaping", "--population", "2", "--no-selection",
                      "--steps", "4500", "--learning-starts", "1000", "--shape-at", "1000", "1500", "2000", "2500",
                      "--actor-hold", "1000", "--anneal-steps", "1000", "--eval-every", "1500", *SHORT],
    "qs-pendulum-flip": ["--task", "Pendulum-v1", "--method", "qshaping", "--heuristic", "corrupt:flip:library",
                         "--population", "2", "--no-selection", "--steps", "1400", "--learning-starts", "400",
                         "--shape-at", "400", "--actor-hold", "600", "--anneal-steps", "800", "--eval-every", "200",
                         *SHORT],
}
RESUME_CASE, RESUME_CRASH_AT = "qs-pendulum", 870  # in the hold (400-1000), 70 steps after a checkpoint


def _train(args: list[str], run_dir: Path, crash_at: int | None = None) -> None:
    cfg = cli.config_from_args(cli.build_parser().parse_args(["train", *TINY, *args]))
    tr = open_run(cfg, run_dir)
    tr.prepare()
    if crash_at is None:
        tr.train()
        return
    crash_training(tr, crash_at)  # a kill between checkpoints: nothing after the last one is saved
    Trainer.resume(run_dir, hooks_for).train()


def _result(run_dir: Path) -> dict:
    return {"metrics": read_metrics(run_dir), "events": json.loads(json.dumps(event_log(run_dir)))}


def run_cases(names: list[str] | None = None) -> dict[str, dict]:
    """Every case's metrics rows and events, keyed by case name (plus the resumed case)."""
    names = list(CASES) + [f"{RESUME_CASE}-resume"] if names is None else names
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            run_dir = Path(tmp) / name
            if name == f"{RESUME_CASE}-resume":
                _train(CASES[RESUME_CASE], run_dir, crash_at=RESUME_CRASH_AT)
            else:
                _train(CASES[name], run_dir)
            out[name] = _result(run_dir)
    return out


if __name__ == "__main__":
    Path(sys.argv[1]).write_text(json.dumps(run_cases(sys.argv[2:] or None), indent=1) + "\n")
