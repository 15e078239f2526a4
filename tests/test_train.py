"""The run loop: determinism, population == single runs, kill-and-resume == uninterrupted, learning."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import crash_training, tiny_config

from qshaping import cli
from qshaping.run import RunError, Trainer, git_output, read_metrics, run_complete

DETERMINISTIC = ("step", "total_env_steps", "member", "return_mean", "return_std", "length_mean",
                 "train_episodes", "train_return_mean", "critic_loss", "actor_loss")


def run(cfg, path: Path) -> list[dict]:
    Trainer.create(cfg, path).train()
    return read_metrics(path)


def test_same_seed_same_metrics_different_seed_different(tmp_path):
    a = run(tiny_config(seed=1), tmp_path / "a")
    b = run(tiny_config(seed=1), tmp_path / "b")
    c = run(tiny_config(seed=2), tmp_path / "c")
    assert len(a) == 3 and a == b
    assert [r["return_mean"] for r in a] != [r["return_mean"] for r in c]


def test_population_equals_single_runs_with_matching_seeds(tmp_path):
    pop = run(tiny_config(seed=10, population=3), tmp_path / "pop")
    for p in range(3):
        single = run(tiny_config(seed=10 + p), tmp_path / f"single{p}")
        mine = [r for r in pop if r["member"] == str(p)]
        keys = [k for k in DETERMINISTIC if k not in ("member", "total_env_steps")]
        assert [{k: r[k] for k in keys} for r in mine] == [{k: r[k] for k in keys} for r in single]
        assert [int(r["total_env_steps"]) for r in mine] == [3 * int(r["step"]) for r in single]


@pytest.mark.parametrize("crash_at", [50, 150, 333, 599])
def test_resume_after_crash_equals_uninterrupted_run(tmp_path, crash_at):
    cfg = tiny_config(population=2)
    full = run(cfg, tmp_path / "full")
    crash_training(Trainer.create(cfg, tmp_path / "crashed"), crash_at)
    resumed = Trainer.resume(tmp_path / "crashed")
    assert resumed.t == (crash_at // 100) * 100
    resumed.train()
    assert read_metrics(tmp_path / "crashed") == full
    assert json.loads((tmp_path / "crashed" / "status.json").read_text())["status"] == "complete"


def test_train_until_stops_with_a_checkpoint_and_resumes_to_the_same_numbers(tmp_path):
    """``train(until=k)`` stops at step k (not on the checkpoint grid) with a checkpoint there; the run is not
    complete, and resuming it to the end gives the uninterrupted run's metrics."""
    cfg = tiny_config()
    full = run(cfg, tmp_path / "full")
    tr = Trainer.create(cfg, tmp_path / "staged")
    tr.train(until=333)
    assert tr.t == 333 and not run_complete(tmp_path / "staged")
    resumed = Trainer.resume(tmp_path / "staged")
    assert resumed.t == 333
    resumed.train()
    assert read_metrics(tmp_path / "staged") == full and run_complete(tmp_path / "staged")


@pytest.mark.parametrize("buffer_size", [1_000_000, 250])
def test_extending_a_finished_run_equals_a_run_created_with_the_longer_budget(tmp_path, buffer_size):
    """The replay capacity min(buffer_size, steps) grows with the budget (1e6) or stays (250) either way."""
    cfg = tiny_config(population=2, td3={"buffer_size": buffer_size})
    full = run(cfg, tmp_path / "full")
    short = run(dataclasses.replace(cfg, steps=400), tmp_path / "ext")
    assert run_complete(tmp_path / "ext") and short == full[:len(short)]
    ext = Trainer.resume(tmp_path / "ext", steps=600)
    assert ext.t == 400 and ext.buffer.capacity == min(buffer_size, 600) and not run_complete(tmp_path / "ext")
    ext.train()
    assert read_metrics(tmp_path / "ext") == full and run_complete(tmp_path / "ext")
    assert json.loads((tmp_path / "ext" / "config.json").read_text())["steps"] == 600
    prov = json.loads((tmp_path / "ext" / "provenance.json").read_text())
    assert [(e["from_steps"], e["to_steps"]) for e in prov["extended"]] == [(400, 600)]
    with pytest.raises(RunError, match="extended, not cut"):
        Trainer.resume(tmp_path / "ext", steps=500)



def test_a_damaged_checkpoint_is_reported_and_an_extension_leaves_the_folder_as_it_was(tmp_path):
    cfg = dataclasses.replace(tiny_config(), steps=400)
    run(cfg, tmp_path / "r")
    before = {n: (tmp_path / "r" / n).read_bytes() for n in ("config.json", "provenance.json", "metrics.csv")}
    for ck in (tmp_path / "r" / "checkpoints").glob("ckpt-*.pt"):
        ck.write_bytes(b"not a checkpoint")
    with pytest.raises(RunError, match="cannot read checkpoint"):
        Trainer.resume(tmp_path / "r", steps=600)
    assert {n: (tmp_path / "r" / n).read_bytes() for n in before} == before

TRAIN_ARGS = ["--task", "Pendulum-v1", "--steps", "3000", "--seed", "4", "--population", "2", "--hidden", "16", "16",
              "--batch-size", "16", "--learning-starts", "100", "--eval-every", "1000", "--eval-episodes", "2",
              "--checkpoint-every", "250", "--no-progress"]


def test_kill_9_then_resume_equals_uninterrupted(tmp_path):
    assert cli.main(["train", *TRAIN_ARGS, "--out", str(tmp_path / "full")]) == 0
    out = tmp_path / "killed"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "qshaping.cli", "train", *TRAIN_ARGS, "--out", str(out)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    latest = out / "checkpoints" / "latest.json"
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            if json.loads(latest.read_text())["step"] >= 1250:
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert json.loads(latest.read_text())["step"] < 3000, "the run finished before it could be killed"
    assert cli.main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert read_metrics(out) == read_metrics(tmp_path / "full")


def test_create_refuses_existing_run_and_resume_refuses_non_run(tmp_path):
    cfg = tiny_config(steps=100)
    run(cfg, tmp_path / "r")
    with pytest.raises(RunError, match="already holds a run"):
        Trainer.create(cfg, tmp_path / "r")
    with pytest.raises(RunError, match="not a run folder"):
        Trainer.resume(tmp_path / "nothing")


def test_run_folder_contents(tmp_path):
    run(tiny_config(steps=200), tmp_path / "r")
    r = tmp_path / "r"
    for name in ("config.json", "provenance.json", "metrics.csv", "status.json", "checkpoints/latest.json"):
        assert (r / name).exists(), name
    prov = json.loads((r / "provenance.json").read_text())
    assert prov["seed"] == 3 and prov["versions"]["torch"]
    assert any((r / "tb").iterdir())


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_provenance_git_queries_never_rewrite_the_index(tmp_path):
    # a plain `git status` refreshes a stale index under .git/index.lock; killed at its timeout on a busy
    # machine, it left that lock behind and blocked the user's next commit
    repo = tmp_path / "repo"
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    (repo / "f.txt").write_text("x")
    subprocess.run(["git", "-C", str(repo), "add", "f.txt"], check=True)
    subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "c"],
                   check=True)
    index = repo / ".git" / "index"
    before = index.read_bytes()
    os.utime(repo / "f.txt", (1e9, 1e9))  # new stat, same content: what makes a plain status rewrite the index
    assert git_output(repo, "status", "--porcelain") == ""
    assert index.read_bytes() == before
    assert git_output(repo, "rev-parse", "HEAD") is not None
    assert git_output(tmp_path, "rev-parse", "HEAD") is None  # not a repository: None, not an exception


def test_ddpg_runs_on_the_same_backbone(tmp_path):
    from qshaping.config import TD3Config

    cfg = dataclasses.replace(tiny_config(method="ddpg", steps=300),
                              td3=TD3Config.ddpg(hidden=(16, 16), batch_size=16, learning_starts=100))
    t = Trainer.create(cfg, tmp_path / "d")
    assert t.agent.q2 is None and t.agent.cfg.policy_delay == 1
    t.train()
    assert [r["step"] for r in read_metrics(tmp_path / "d")] == ["200", "300"]  # every 200 and at the end


def test_td3_ln_is_td3_with_layernorm_critics_and_trains(tmp_path):
    """`--method td3-ln`: a named baseline, TD3 with LayerNorm critics and nothing else changed."""
    from qshaping.methods import hooks_for

    p = cli.build_parser()
    base = ["train", "--task", "Pendulum-v1", "--steps", "300", "--hidden", "16", "16", "--learning-starts", "100"]
    td3, ln = (cli.config_from_args(p.parse_args(base + ["--method", m])) for m in ("td3", "td3-ln"))
    assert ln.td3.critic_layer_norm and not td3.td3.critic_layer_norm
    assert dataclasses.replace(ln, method="td3", td3=dataclasses.replace(ln.td3, critic_layer_norm=False)) == td3
    assert hooks_for(ln) == []
    mw = cli.config_from_args(p.parse_args(["train", "--task", "door-close", "--method", "td3-ln"]))
    assert (mw.td3.critic_layer_norm, mw.td3.n_step, mw.td3.policy_delay) == (True, 20, 8)  # on the recipe's backbone
    tr = Trainer.create(dataclasses.replace(ln, eval=dataclasses.replace(ln.eval, every=150, episodes=1)),
                        tmp_path / "ln", hooks_for(ln))
    tr.train()
    assert tr.agent.q1.norms is not None and tr.agent.actor.norms is None and len(read_metrics(tmp_path / "ln")) == 2
