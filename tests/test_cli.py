"""The command line: listing, clear errors for bad input, and the demo's outputs."""

from __future__ import annotations

import json

from qshaping import cli
from qshaping.run import read_metrics


def test_tasks_lists_all_twenty(capsys):
    assert cli.main(["tasks"]) == 0
    out = capsys.readouterr().out
    for tid in ("Pendulum-v1", "Humanoid-v5", "door-close", "window-open", "Fixedwing-Waypoints-v3"):
        assert tid in out
    assert cli.main(["tasks", "--describe", "door-close"]) == 0
    assert "obs[38]" in capsys.readouterr().out


def test_unknown_task_is_a_clear_error(capsys, tmp_path):
    assert cli.main(["train", "--task", "Pendulum-v2", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'Pendulum-v2'" in err and "Pendulum-v1" in err
    assert not (tmp_path / "r").exists()


def test_bad_values_and_non_runs_are_clear_errors(capsys, tmp_path):
    assert cli.main(["train", "--steps", "0", "--out", str(tmp_path / "r")]) == 2
    assert "steps must be >= 1" in capsys.readouterr().err
    assert cli.main(["train", "--resume", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err


def test_resume_with_steps_extends_a_finished_run_and_refuses_to_cut_it(capsys, tmp_path):
    r = tmp_path / "r"
    assert cli.main(["train", "--steps", "50", "--hidden", "8", "--learning-starts", "20", "--eval-every", "25",
                     "--eval-episodes", "1", "--out", str(r), "--no-progress"]) == 0
    assert cli.main(["train", "--resume", str(r), "--steps", "40", "--no-progress"]) == 2
    assert "extended, not cut" in capsys.readouterr().err
    assert cli.main(["train", "--resume", str(r), "--steps", "75", "--no-progress"]) == 0
    steps = [int(row["step"]) for row in read_metrics(r)]
    assert steps == [25, 50, 75] and json.loads((r / "status.json").read_text())["status"] == "complete"


def test_existing_run_is_never_overwritten(capsys, tmp_path):
    args = ["train", "--steps", "50", "--hidden", "8", "--learning-starts", "20", "--eval-episodes", "1",
            "--out", str(tmp_path / "r"), "--no-progress"]
    assert cli.main(args) == 0
    before = (tmp_path / "r" / "metrics.csv").read_text()
    assert cli.main(args) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (tmp_path / "r" / "metrics.csv").read_text() == before


def test_demo_compares_qshaping_with_td3_and_writes_a_png(capsys, tmp_path):
    assert cli.main(["demo", "--steps", "600", "--hidden", "16", "16", "--eval-every", "300",
                     "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "td3" in out and "qshaping" in out and "steps to threshold" in out
    png = tmp_path / "learning_curves.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "qshaping" / "heuristic" / "program.py").exists()


def test_docs_options_page_is_the_generated_table():
    """docs/options.md lists every option with its default and recipe: regenerate it when a field changes
    (`qshaping options --markdown > docs/options.md`)."""
    from pathlib import Path

    from qshaping.options import options_table

    page = Path(__file__).resolve().parents[1] / "docs" / "options.md"
    assert page.read_text() == options_table(markdown=True)
