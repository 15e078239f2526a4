"""benchmarks/diagnostics/{rs_late_bonus,buffer_windows}.py: reading a run's replay buffer from its checkpoint."""

from __future__ import annotations

import sys

import numpy as np
from conftest import load_benchmark, tiny_config

from qshaping.run import Trainer


def test_last_transitions_reads_the_newest_rows_of_a_full_or_wrapped_buffer():
    mod = load_benchmark("diagnostics/rs_late_bonus")
    rows = np.arange(10, dtype=np.float32)
    col = lambda: np.stack([rows[:, None], 100 + rows[:, None]])  # noqa: E731  (2 members, 10 rows, 1 column)
    buf = {"pos": 4, "size": 10, "capacity": 10, "obs": col(), "actions": col(), "rewards": col()[..., 0]}
    s, a, r = mod.last_transitions(buf, member=1, n=6)  # wrapped: rows 8, 9, 0, 1, 2, 3 are the newest
    assert s[:, 0].tolist() == a[:, 0].tolist() == r.tolist() == [108, 109, 100, 101, 102, 103]
    part = {**buf, "pos": 7, "size": 7}
    assert mod.last_transitions(part, member=0, n=3)[2].tolist() == [4, 5, 6]


def test_buffer_windows_prints_one_line_per_member_and_window(tmp_path, monkeypatch, capsys):
    Trainer.create(tiny_config(steps=300, population=2), tmp_path / "r").train()
    monkeypatch.setattr(sys, "argv", ["buffer_windows.py", str(tmp_path / "r"), "--every", "100"])
    load_benchmark("diagnostics/buffer_windows").main()
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("step 300") and len(lines) == 1 + 2 * 3
    assert [l.split(":")[0].strip() for l in lines[1:4]] == ["member 0 [0-100)", "member 0 [100-200)",
                                                            "member 0 [200-300)"]
