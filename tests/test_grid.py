"""The experiment grid (issue 16): metrics with known answers, presets, the store, resume and failures, the
report, and the Ray backend on a local instance. Tiny runs (16-16 networks, a few hundred steps)."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from qshaping.experiments import grid as G
from qshaping.experiments.metrics import (Curve, clip_improvement, curve_band, first_hit, improvement, normalised,
                                          steps_to_threshold, sustained_hit, threshold)
from qshaping.experiments.store import ResultsStore, open_store

TINY_SET = {"eval.every": 200, "eval.episodes": 1, "td3.hidden": [16, 16], "td3.batch_size": 16,
            "td3.learning_starts": 100}


def tiny_preset(**kw) -> G.Preset:
    """One Pendulum-v1 task, TD3 and Q-shaping (P = 2 keeping 1), 400 steps: each cell takes seconds."""
    qs_set = {"shaping.at": [100], "shaping.q_steps": 10, "shaping.policy_steps": 10, "shaping.actor_hold": 50,
              "shaping.anneal_steps": 100, "shaping.trust_episodes": 0, "shaping.n_states": 64, "selection.at": 200}
    base = dict(name="tiny", tasks=("Pendulum-v1",), methods=("td3", "qshaping"), seeds=1, retries=1,
                budget={"gymnasium": 400}, set=TINY_SET,
                method={"qshaping": {"population": 2, "keep": 1, "set": qs_set}},
                references={"Pendulum-v1": {"low": -1400.0, "high": -150.0}})
    base.update(kw)
    return G.Preset(**base)


# -- metrics on synthetic curves -------------------------------------------------------------------------
def test_hits_never_reached_negative_returns_and_a_dip_after_the_first_hit():
    x = np.array([1000, 2000, 3000, 4000, 5000])
    never = np.array([-900.0, -800, -700, -650, -600])
    thr = threshold(peak=-100.0, floor=-1000.0)  # 80% of the way from -1000 to -100
    assert thr == pytest.approx(-280.0)
    assert first_hit(x, never, thr) is None and sustained_hit(x, never, thr) is None
    dip = np.array([-900.0, -250, -500, -200, -150])  # hits at 2000, falls below, back for good at 4000
    assert first_hit(x, dip, thr) == 2000 and sustained_hit(x, dip, thr) == 4000
    c = Curve(member=0, steps=x, cost=2 * x, returns=dip, success=None)
    assert steps_to_threshold([c], thr) == {"first_steps": 2000, "sustained_steps": 4000, "first_cost": 4000,
                                            "sustained_cost": 8000}


def test_improvement_is_the_papers_ratio_with_honest_kinds_and_the_clip_only_for_the_chart():
    assert improvement(10_000, 15_000, 20_000) == (pytest.approx(50.0), "exact")
    assert improvement(5_000, None, 20_000) == (pytest.approx(300.0), "lower bound")  # TD3 never: a lower bound
    assert improvement(None, 5_000, 20_000) == (None, "none")
    assert improvement(20_000, 10_000, 20_000)[0] == pytest.approx(-50.0)  # slower than the baseline
    assert clip_improvement(300.0) == 150.0 and clip_improvement(-20.0) == -20.0 and clip_improvement(None) is None
    assert normalised(-150.0, -1400.0, -150.0) == 1.0 and normalised(-1400.0, -1400.0, -150.0) == 0.0


def test_curve_band_brackets_the_mean_and_is_zero_width_for_one_agent():
    x = np.array([1, 2, 3])
    cs = [Curve(m, x, x, np.array([m, 10.0 + m, 20.0 + m]), None) for m in range(5)]
    xs, mean, lo, hi = curve_band(cs)
    assert list(xs) == [1, 2, 3] and np.allclose(mean, [2, 12, 22])
    assert np.all(lo <= mean) and np.all(mean <= hi) and np.all(hi - lo > 0)
    _, m1, lo1, hi1 = curve_band(cs[:1])
    assert np.allclose(lo1, m1) and np.allclose(hi1, m1)


# -- presets ----------------------------------------------------------------------------------------------
def test_shipped_presets_expand_with_their_costs_and_checks():
    smoke = G.load_preset("smoke")
    cells = G.expand(smoke)
    assert [c.key for c in cells] == ["Pendulum-v1/td3/default/-/s0", "Pendulum-v1/qshaping/default/library/s0",
                                      "MountainCarContinuous-v0/td3/default/-/s0",
                                      "MountainCarContinuous-v0/qshaping/default/library/s0"]
    qs = cells[1].config
    assert qs.steps == 3000 and qs.population == 2 and qs.selection.keep == 1 and qs.td3.hidden == (64, 64)
    assert G.cell_env_steps(qs) == 2 * 2000 + 1000  # the dropped member is charged up to the selection
    est = G.estimate_cost(cells, workers=2)
    assert est.cells == 4 and est.env_steps == 2 * (3000 + 5000) and 0 < est.hours < 0.5
    small = G.expand(G.load_preset("cpu-small"))
    assert len({c.task for c in small}) == 20 and {"td3", "sac", "qshaping"} <= {c.method for c in small}
    assert {c.config.steps for c in small if c.task == "door-close"} == {60_000}
    # the pre-flight runs every (task, method) pair of cpu-small briefly, with every phase inside its budget
    pre = G.expand(G.load_preset("preflight"))
    assert {(c.task, c.method) for c in pre} == {(c.task, c.method) for c in small}
    for c in (c.config for c in pre):
        phases = [*(c.shaping.at if c.shaping else ()), *(c.reward_shaping.relabel_at if c.reward_shaping else ()),
                  *((c.selection.at,) if c.selection else ())]
        assert c.steps == 800 and all(step < c.steps for step in phases)
    # the MetaWorld recipe has no Eq. 1: "without Eq. 1" is the default there, run once
    abl = G.expand(G.load_preset("ablation"))
    assert {c.same_as.split("/")[2] for c in abl if c.same_as} == {"default"}
    assert {c.variant for c in abl if c.same_as} == {"no-eq1"}
    paper = G.load_preset("paper")
    assert paper.seeds == 10 and paper.method["qshaping"]["population"] == 20
    with pytest.raises(G.GridError, match="unknown key"):
        G.preset_from_dict({"name": "x", "tasks": [], "methods": [], "budgte": {}})
    with pytest.raises(G.GridError, match="exceeds seed_stride"):
        G.expand(dataclasses.replace(tiny_preset(), seed_stride=1))


# -- the grid: skip, resume, fail, rebuild ------------------------------------------------------------------
def _inline(monkeypatch):
    """Run the cells in this process, one after another, through the same driver (run_grid's retries, store and
    records); the process pool itself runs in `qshaping grid run smoke`, and worker processes in the Ray test."""
    def run_local(jobs, workers, on_result, on_start, tick, tick_s):
        queue = list(jobs)
        while queue:
            job = queue.pop(0)
            on_start(job)
            if on_result(G.run_cell(job)):
                queue.append(job)
    monkeypatch.setattr(G, "_run_local", run_local)


def test_grid_resumes_a_killed_cell_skips_finished_ones_counts_a_failure_and_rebuilds_its_store(tmp_path, monkeypatch):
    from qshaping.methods import open_run
    from qshaping.run import read_metrics, run_complete

    _inline(monkeypatch)
    preset = tiny_preset(methods=("td3", "qshaping"), providers=("library", "file:/nonexistent/program.py"))
    out = tmp_path / "grid"
    cells = G.expand(preset)
    td3 = next(c for c in cells if c.method == "td3")
    # a cell killed at step 300 (checkpoint at 200): it must resume, not restart
    run_dir = out / "runs" / td3.dirname
    G.write_grid_file(out, preset)
    job = G.job_for(td3, out / "runs")
    G._write_record(run_dir, {**{k: job[k] for k in ("key", "task", "method", "variant", "provider", "seed",
                                                      "group", "config_hash")},
                              "attempts": [{"started": "then"}]})  # its process died: no "ended"
    run = open_run(td3.config, run_dir)
    run.train(until=200)
    assert not run_complete(run_dir)
    lines = []
    counts = G.run_grid(preset, out, workers=1, say=lines.append)
    assert counts == {"done": 2, "failed": 1}
    assert run_complete(run_dir)
    record = json.loads((run_dir / G.CELL_FILE).read_text())
    assert record["attempts"][0]["interrupted"] and record["attempts"][1]["error"] is None
    assert [int(r["step"]) for r in read_metrics(run_dir)] == [200, 400]  # resumed: one row per evaluation
    failed = [l for l in lines if "FAILED" in l]
    assert len(failed) == 1 and "file:/nonexistent/program.py" in failed[0] and any("retry" in l for l in lines)
    store = ResultsStore(out / G.STORE_FILE)
    rows = {r["key"]: r for r in store.rows()}
    bad = next(r for r in rows.values() if r["status"] == "failed")
    assert bad["failures"] == 2 and "nonexistent" in bad["error"]  # 1 + retries attempts
    good = rows["Pendulum-v1/qshaping/default/library/s0"]
    assert good["env_steps"] == 2 * 200 + 200 and good["threshold"] is not None
    assert json.loads(good["heuristic_json"])["provider"] == "library"
    before = {k: (r["status"], r["final_return"], r["threshold"], r["first_steps"]) for k, r in rows.items()}
    store.close()
    # finished cells are skipped, a failure whose attempts are used up is not retried, nothing is rerun
    mtime = (run_dir / "metrics.csv").stat().st_mtime_ns
    lines2 = []
    assert G.run_grid(preset, out, workers=1, say=lines2.append) == {"done": 2, "failed": 1}
    assert (run_dir / "metrics.csv").stat().st_mtime_ns == mtime
    assert any(l.startswith("skip") for l in lines2) and not any("done " in l and "[" in l for l in lines2)
    # a deleted store is rebuilt from the run folders with the same rows
    (out / G.STORE_FILE).unlink()
    rebuilt = {r["key"]: (r["status"], r["final_return"], r["threshold"], r["first_steps"])
               for r in open_store(out).rows()}
    assert rebuilt == before


def test_report_renders_from_a_tiny_finished_grid_and_updates_marked_blocks(tmp_path, monkeypatch):
    from qshaping.experiments import report as R

    _inline(monkeypatch)
    out = tmp_path / "grid"
    no_eq2 = G.Variant("no-eq2", "without Eq. 2", methods=("qshaping",), set={"shaping.policy_shaping": False})
    G.run_grid(tiny_preset(variants=(no_eq2,)), out, workers=1, say=lambda s: None)
    paths = R.build_report(out, llm_samples=1, llm_providers=("library",), reps=100)
    md = paths["markdown"].read_text()
    table2 = re.search(r"^\| without Eq. 2 \| (.*) \|$", md, re.M)  # steps, the final return of 1 agent, the terms
    assert table2 and re.fullmatch(r"\S+ / \S+; final -?[\d.]+ \(1\); Eq. 1", table2.group(1))
    assert re.search(r"^\| qshaping \(the preset's setting\) \| .*; Eq. 1 \+ Eq. 2 \|$", md, re.M)
    own = R.readme_block(out, own=True)
    assert own.startswith(R.markers("tiny")[0]) and "Table 2 (ablations)" in own and table2.group(0) in own
    for section in ("Steps to 80% of the peak", "Improvement over the best baseline", "Aggregates across tasks",
                    "Table 1", "Table 2", "Cost of every cell", "Heuristic provenance", "claims beside ours"):
        assert section in md
    assert "+16.87%" in md and "| `library` | 1 | 1 | 100%" in md
    assert "intervals are points" in md  # one seed: the rliable CIs are flagged as degenerate
    assert (out / "report" / "curves" / "Pendulum-v1.png").stat().st_size > 1000
    page = paths["html"].read_text()
    assert "data:image/png;base64," in page and "<table>" in page
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{R.BEGIN}\nold table\n{R.END}\nrest\n")
    assert R.update_marked_block(readme, R.readme_block(out))
    text = readme.read_text()
    assert "old table" not in text and "Pendulum-v1" in text and text.startswith("intro") and text.endswith("rest\n")
    assert "| task (budget, threshold, peak) | td3 | qshaping |" in text  # the steps table, the compared method last
    assert "is behind" in text and "| claim | paper | ours |" in text
    plain = tmp_path / "plain.md"
    plain.write_text("no markers\n")
    assert not R.update_marked_block(plain, R.readme_block(out)) and plain.read_text() == "no markers\n"
    with pytest.raises(ValueError, match="markers"):
        R.update_marked_block(readme, "a block without its markers")


def test_table_1_averages_each_provider_over_tasks_and_ends_before_its_notes():
    """Table 1's rows average the checks over tasks and sum tokens; the table ends with a blank line (a line of
    text right after it would be read as one more row); the legend names only the providers in the table."""
    from qshaping.experiments.report import _llm_table
    from qshaping.heuristics.contract import CHECK_NAMES

    def row(provider, task, score, tokens):
        return {"provider": provider, "task": task, "checks": {n: score for n in CHECK_NAMES}, "average": score,
                "all_passed": score, "usage": {"total_tokens": tokens}}

    q = {"samples": 3, "skipped": ["openai: no API key"],
         "rows": [row("library", "a", 100.0, 0), row("local", "a", 0.0, 500), row("local", "b", 50.0, 700)]}
    lines = _llm_table(q)
    assert lines[2].startswith("| `library` | 1 | 3 | 100% |")
    assert lines[3].startswith("| `local` | 2 | 3 | 25% |") and lines[3].endswith("| 25.0% | 25% | 1,200 |")
    assert lines[4] == "" and lines[5] == "- not run: openai: no API key"
    assert lines[6] == "- `library`: our hand-written programs" and lines[7].startswith("- `local`: a small")
    assert lines[8] == "" and not any("corrupt" in l for l in lines[6:8])  # only the providers in the table
    q["rows"].append({**row("openai:gpt-x", "a", 100.0, 9), "model": "gpt-x"})  # the recorded model is named
    assert _llm_table(q)[9] == "- `openai:gpt-x`: model `gpt-x`"


def test_table_1_caches_each_provider_and_task_and_measures_only_what_is_missing(tmp_path, monkeypatch):
    """Table 1 is cached per (provider, task): cached rows are served without running anything, a missing row is
    measured and added, and a provider that fails on one task is named with it in ``skipped``, goes on with the
    other tasks, and on the next call runs only the task it missed (so the slow local model can be measured in
    parts)."""
    import qshaping.heuristics.pipeline as pipeline
    from qshaping.experiments.report import llm_quality
    from qshaping.heuristics.providers import ProviderError

    def row(p, t="Pendulum-v1"):
        return {"provider": p, "model": "", "task": t, "samples": 1, "checks": {}, "average": 42.0,
                "all_passed": 0.0, "usage": {}}

    cache = {"rows": [row("library"), row("local")]}
    path = tmp_path / "llm_quality.json"
    path.write_text(json.dumps(cache))
    q = llm_quality(["Pendulum-v1"], tmp_path, samples=1, providers=["library"])
    assert q["providers"] == ["library"] and q["rows"] == [row("library")] and q["skipped"] == []
    # served from the cache, whether or not the local model's packages are installed
    q = llm_quality(["Pendulum-v1"], tmp_path, samples=1, providers=["local", "library"])
    assert q["rows"] == [row("local"), row("library")] and q["skipped"] == []
    assert json.loads(path.read_text()) == cache  # served, not rewritten
    # another sample count is another row: measured now (the corrupt variant passes the contract by design)
    q = llm_quality(["Pendulum-v1"], tmp_path, samples=2, providers=["corrupt:flip:library"])
    assert [(r["provider"], r["samples"], r["average"]) for r in q["rows"]] == [("corrupt:flip:library", 2, 100.0)]
    assert len(json.loads(path.read_text())["rows"]) == 3  # added to the cache, nothing dropped

    calls, failed = [], []
    real = pipeline.evaluate_provider

    def flaky(provider, task, *a, **kw):  # the second task fails on its first try (a dropped connection, say)
        calls.append(task.id)
        if task.id == "MountainCarContinuous-v0" and not failed:
            failed.append(task.id)
            raise ProviderError("the server went away")
        return real(provider, task, *a, **kw)

    monkeypatch.setattr(pipeline, "evaluate_provider", flaky)
    tasks = ["Pendulum-v1", "MountainCarContinuous-v0", "InvertedPendulum-v5"]
    q = llm_quality(tasks, tmp_path, samples=1, providers=["corrupt:swap:library"])
    assert [r["task"] for r in q["rows"]] == ["Pendulum-v1", "InvertedPendulum-v5"]  # the third task still ran
    assert q["skipped"] == ["corrupt:swap:library on MountainCarContinuous-v0: the server went away"]
    del calls[:]
    q = llm_quality(tasks[:2], tmp_path, samples=1, providers=["corrupt:swap:library", "library"])
    assert calls == ["MountainCarContinuous-v0", "MountainCarContinuous-v0"]  # only the rows not yet cached
    assert [(r["provider"], r["task"]) for r in q["rows"]] == [("corrupt:swap:library", t) for t in tasks[:2]] + [
        ("library", "Pendulum-v1"), ("library", "MountainCarContinuous-v0")] and q["skipped"] == []
    assert q["rows"][2] == row("library")  # the cached row, not a new measurement


def test_table_1_without_a_sandbox_says_so_and_caches_nothing(tmp_path, monkeypatch):
    """No sandbox: no provider's program is run, the table says why, and nothing is cached (the next report tries
    again, rather than serving an empty table)."""
    import qshaping.heuristics.sandbox as sandbox
    from qshaping.experiments.report import llm_quality

    monkeypatch.setattr(sandbox, "isolation_info", lambda: {"available": False, "problem": "no bwrap here"})
    q = llm_quality(["Pendulum-v1"], tmp_path, samples=1, providers=["library"])
    assert q["rows"] == [] and q["skipped"] == ["every provider: the sandbox is unavailable (no bwrap here)"]
    assert not (tmp_path / "llm_quality.json").exists()


def test_ray_backend_runs_two_cells_on_a_local_instance(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "grid"
    preset = tiny_preset(methods=("td3",), seeds=2, budget={"gymnasium": 200})
    counts = G.run_grid(preset, out, backend="ray", workers=2, say=lambda s: None, tick_s=5)
    assert counts == {"done": 2}
    rows = open_store(out).rows()
    assert {r["seed"] for r in rows} == {0, 100} and all(r["env_steps"] == 200 for r in rows)
    pids = {json.loads((Path(r["run_dir"]) / G.CELL_FILE).read_text())["attempts"][0]["pid"] for r in rows}
    assert len(pids) >= 1 and __import__("os").getpid() not in pids  # ran in Ray's workers


def test_a_cell_held_by_another_process_is_left_to_it_and_a_second_driver_is_refused(tmp_path, monkeypatch):
    """Two processes never train one run folder: a cell whose lock is held is answered "busy" (not an attempt),
    and a second driver on a grid whose driver is alive is refused."""
    import fcntl
    import os
    import socket

    _inline(monkeypatch)
    preset = tiny_preset(methods=("td3",))
    out = tmp_path / "grid"
    cell = G.expand(preset)[0]
    job = G.job_for(cell, out / "runs")
    run_dir = Path(job["run_dir"])
    run_dir.mkdir(parents=True)
    with open(run_dir / G.CELL_LOCK, "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # as a live process training it would hold it
        res = G.run_cell(job)
        assert res["status"] == "busy" and "another process" in res["error"]
        assert not (run_dir / "config.json").exists()
        lines = []
        # not run and not counted as an attempt (the holder here wrote no attempt record, so: pending)
        assert G.run_grid(preset, out, workers=1, say=lines.append) == {"pending": 1}
        assert any(l.startswith("busy") for l in lines)
    (out / G.LOCK_FILE).write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname()}))
    with pytest.raises(G.GridError, match="another grid driver"):
        G.run_grid(preset, out, workers=1, say=lambda _: None)


def test_a_cell_shows_running_only_while_a_process_holds_it(tmp_path):
    """A cell whose last attempt never ended is "running" while its lock is held and "pending" once its
    process is gone (killed under an earlier driver), so `grid status` and the report never count a dead cell as
    running."""
    import fcntl

    cell = G.expand(tiny_preset(methods=("td3",)))[0]
    job = G.job_for(cell, tmp_path / "runs")
    run_dir = Path(job["run_dir"])
    G._write_record(run_dir, {**{k: job[k] for k in ("key", "task", "method", "variant", "provider", "seed",
                                                      "group", "config_hash")}, "attempts": [{"started": "then"}]})
    store = ResultsStore(tmp_path / G.STORE_FILE)
    store.sync([cell], tmp_path / "runs")
    assert store.rows()[0]["status"] == "pending"
    with open(run_dir / G.CELL_LOCK, "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        store.index(run_dir, cell.key)
        assert store.rows()[0]["status"] == "running"
        assert open_store(tmp_path).rows()[0]["status"] == "running"
    # the process is gone and nothing re-indexed the cell: opening the store (status, report) reads it again
    assert store.rows()[0]["status"] == "running"
    assert open_store(tmp_path).rows()[0]["status"] == "pending"


def test_pool_workers_die_with_their_driver(tmp_path):
    """A killed driver leaves no orphan: its pool workers get SIGKILL (they would otherwise go on training a
    cell that the next driver starts again)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    driver = subprocess.Popen([sys.executable, "-c", """if True:
        import multiprocessing as mp, os, sys, time
        from concurrent.futures import ProcessPoolExecutor
        from qshaping.experiments.grid import _die_with_parent
        if __name__ == "__main__":
            pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=_die_with_parent)
            print(pool.submit(os.getpid).result(), flush=True)
            pool.submit(time.sleep, 60)
            time.sleep(60)
    """], stdout=subprocess.PIPE, text=True)
    worker = int(driver.stdout.readline())
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait()
    for _ in range(100):
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        os.kill(worker, signal.SIGKILL)
        pytest.fail("the pool worker outlived its driver")


def test_cells_run_seed_by_seed(tmp_path, monkeypatch):
    """A grid stopped part-way has every method on the same seeds: the cells go to the workers seed by seed."""
    handed = []
    monkeypatch.setattr(G, "_run_local", lambda jobs, *a, **k: handed.extend(j["key"] for j in jobs))
    G.run_grid(tiny_preset(methods=("td3", "qshaping"), seeds=2), tmp_path / "grid", workers=1, say=lambda _: None)
    assert [k.split("/")[1] + "/" + k.split("/")[-1] for k in handed] == [
        "td3/s0", "qshaping/s0", "td3/s100", "qshaping/s100"]


def test_a_grid_copies_the_cells_another_grid_finished_with_the_same_configuration(tmp_path, monkeypatch):
    """--reuse: a cell that another grid finished with the same configuration is copied (without its
    checkpoints), not trained, even where its config.json predates a field; a cell whose configuration differs
    (another budget) is trained."""
    from qshaping.run import read_metrics, run_complete

    _inline(monkeypatch)
    first = tmp_path / "first"
    assert G.run_grid(tiny_preset(methods=("td3",)), first, workers=1, say=lambda _: None) == {"done": 1}
    # a field added after the cell was trained, at the value it had then, does not hide the cell
    (path := next((first / "runs").iterdir()) / "config.json").write_text(json.dumps(
        {**(c := json.loads(path.read_text())), "experimental": {k: v for k, v in c["experimental"].items()
                                                                 if k != "actor_warmup"}}))
    (rec := path.parent / G.CELL_FILE).write_text(json.dumps({**json.loads(rec.read_text()),
                                                             "config_hash": "hash-before-the-field"}))
    # the second grid: the same td3 cell, and td3 at another budget on a second task
    second = tiny_preset(name="second", methods=("td3",), tasks=("Pendulum-v1", "MountainCarContinuous-v0"),
                         budget={"Pendulum-v1": 400, "gymnasium": 200},
                         references={"Pendulum-v1": {"low": -1400.0, "high": -150.0},
                                     "MountainCarContinuous-v0": {"low": -30.0, "high": 90.0}})
    cells = G.expand(second)
    trained = []
    real_run_cell = G.run_cell
    monkeypatch.setattr(G, "run_cell", lambda job: trained.append(job["key"]) or real_run_cell(job))
    lines = []
    assert G.run_grid(second, tmp_path / "second", workers=1, say=lines.append, reuse=[first]) == {"done": 2}
    assert trained == ["MountainCarContinuous-v0/td3/default/-/s0"] and any(l.startswith("copied 1") for l in lines)
    src = first / "runs" / cells[0].dirname
    dst = tmp_path / "second" / "runs" / cells[0].dirname
    assert run_complete(dst) and read_metrics(dst) == read_metrics(src)
    assert not (dst / "checkpoints").exists() and (src / "checkpoints").is_dir()
    record = json.loads((dst / G.CELL_FILE).read_text())
    assert record["reused_from"]["run_dir"] == str(src) and record["attempts"] == json.loads(
        (src / G.CELL_FILE).read_text())["attempts"]
    row = {r["key"]: r for r in open_store(tmp_path / "second").rows()}[cells[0].key]
    assert row["status"] == "done" and row["final_return"] is not None
    # nothing is copied over a cell this grid has already started or finished
    assert G.reusable_cells(cells, tmp_path / "second" / "runs", [first]) == []
    with pytest.raises(G.GridError, match="no grid there"):
        G.reusable_cells(cells, tmp_path / "second" / "runs", [tmp_path / "nowhere"])


def test_the_report_lists_a_failed_cell_with_its_error_and_groups_the_other_missing_cells_by_seed():
    from qshaping.experiments.report import missing_cell_lines

    def row(seed, status="pending", error=None, method="td3"):
        return {"key": f"Pendulum-v1/{method}/default/-/s{seed}", "seed": seed, "status": status, "error": error}

    lines = missing_cell_lines([row(200), row(0), row(100, "failed", "ValueError: bad\ntraceback"),
                                row(300, "running"), row(0, method="sac")])
    assert lines == ["- `Pendulum-v1/td3/default/-/s100`: failed (ValueError: bad)",
                     "- `Pendulum-v1/td3/default/-`: pending, seeds 0, 200",
                     "- `Pendulum-v1/td3/default/-`: running, seed 300",
                     "- `Pendulum-v1/sac/default/-`: pending, seed 0"]


def test_the_readme_block_says_where_the_compared_method_is_behind():
    from qshaping.experiments.report import behind

    def h(s):
        return {"first_steps": s, "sustained_steps": s, "first_cost": s, "sustained_cost": s}

    hits = {"qshaping": h(25_000), "qshaping@after": h(5_000), "ddpg": h(15_000), "crossq": h(25_000),
            "td3": h(None), "sac": h(20_000), "qshaping[no_eq1]": h(1_000), "qshaping{corrupt}": h(1_000)}
    # sooner is behind-making, a tie is not, "never" is later than any step; variants and @after are not rivals
    assert behind(hits, "qshaping") == [("ddpg", 15_000, 25_000), ("sac", 20_000, 25_000)]
    assert behind({"qshaping": h(None), "td3": h(None), "ppo": h(30_000)}, "qshaping") == [("ppo", 30_000, None)]
    assert behind({"qshaping": h(5_000), "td3": h(None)}, "qshaping") == []


def test_the_readme_block_is_written_from_the_summary_with_both_step_axes(tmp_path):
    from qshaping.experiments.report import BEGIN, END, readme_block

    def h(steps, cost=None):
        return {"first_steps": steps, "sustained_steps": steps, "first_cost": cost or steps,
                "sustained_cost": cost or steps}

    # Q-shaping with 2 members keeping 1: 10,000 per agent is 20,000 env steps per reported agent
    task = {"threshold": -300.0, "peak": -110.0, "budget": 20_000, "agents": {"td3": 3, "sac": 3, "qshaping": 3},
            "hits": {"qshaping": h(10_000, 20_000), "qshaping@after": h(5_000, 10_000), "sac": h(15_000),
                     "td3": h(None)}}
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "summary.json").write_text(json.dumps(
        {"preset": "p", "commit": "abc", "counts": {"done": 3}, "compare": "qshaping",
         "methods": ["qshaping", "td3", "sac"], "tasks": {"Pendulum-v1": task}, "claims": ["claims here"]}))
    block = readme_block(tmp_path)
    assert block.startswith(BEGIN) and block.endswith(END) and "claims here" in block
    assert "| task (budget, threshold, peak) | td3 | sac | qshaping |" in block  # the compared method last
    assert ("| Pendulum-v1 (20,000, -300.0, -110.0) | never (3) | 15,000 (3) | 10,000 (3; 20,000 env steps), "
            "5,000 after shaping |") in block
    assert "behind no other method on these tasks (sustained, per agent)" in block
    assert "`qshaping` is behind Pendulum-v1: sac (15,000 against 20,000)." in block


def test_a_presets_own_block_adds_final_returns_and_leaves_the_readme_block_alone(tmp_path):
    from qshaping.experiments.report import BEGIN, END, markers, readme_block, update_marked_block

    def h(steps):
        return {"first_steps": steps, "sustained_steps": steps, "first_cost": steps, "sustained_cost": steps}

    tasks = {"Hopper-v5": {"threshold": 2000.0, "peak": 2500.0, "budget": 50_000, "agents": {"td3": 1, "qshaping": 1},
                           "hits": {"td3": h(None), "qshaping": h(None)}, "final": {"td3": 419.6, "qshaping": 328.8}},
             # a task that the compared method has not run yet: a row, but no "behind" verdict against it
             "Ant-v5": {"threshold": 900.0, "peak": 1000.0, "budget": 50_000, "agents": {"td3": 1},
                        "hits": {"td3": h(40_000)}, "final": {"td3": 950.0}}}
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "summary.json").write_text(json.dumps(
        {"preset": "cpu-small", "commit": "abc", "counts": {"done": 3, "pending": 5}, "compare": "qshaping",
         "methods": ["td3", "qshaping"], "tasks": tasks, "claims": ["claims"]}))
    begin, end = markers("cpu-small")
    block = readme_block(tmp_path, own=True)
    assert block.startswith(begin) and block.endswith(end) and "--update-docs" in block
    assert "| Hopper-v5 | 419.6 | 328.8 |" in block and "| Ant-v5 | 950.0 | - |" in block
    assert "| Ant-v5 (50,000, 900.0, 1000.0) | 40,000 (1) | - |" in block
    assert "behind no other method" in block  # Ant-v5's TD3 is no rival while qshaping has no cell there
    assert "Final return" not in readme_block(tmp_path)  # the README's block keeps one steps table
    doc = tmp_path / "results.md"
    doc.write_text(f"{BEGIN}\nreadme\n{END}\nprose\n{begin}\nstale\n{end}\nend\n")
    assert update_marked_block(doc, block)
    text = doc.read_text()
    assert "readme" in text and "stale" not in text and "| Hopper-v5 | 419.6 | 328.8 |" in text
    assert text.endswith(end + "\nend\n") and not update_marked_block(tmp_path / "report" / "summary.json", block)


def test_the_improvement_claims_are_not_called_reproduced_when_qshaping_never_reaches_a_task_that_td3_does():
    """The paper's mean improvement leaves out the tasks where Q-shaping never reached the threshold; the claims
    table says how many it averaged, and a task where TD3 (or the best baseline) got there and Q-shaping did not
    makes the verdict "not reproduced", however large the mean."""
    from qshaping.experiments.report import TaskResult, claims_table, mean_improvement

    def h(steps):
        return {"first_steps": steps, "sustained_steps": steps, "first_cost": steps, "sustained_cost": steps}

    won = TaskResult("Pendulum-v1", 20_000, {"qshaping": [], "td3": [], "sac": []},
                     hits={"qshaping": h(5_000), "td3": h(15_000), "sac": h(None)})
    lost = TaskResult("Hopper-v5", 50_000, {"qshaping": [], "td3": []}, hits={"qshaping": h(None), "td3": h(40_000)})
    tie = TaskResult("Walker2d-v5", 50_000, {"qshaping": [], "td3": []}, hits={"qshaping": h(None), "td3": h(None)})
    claims = lambda tasks: [l for l in claims_table(tiny_preset(), tasks, "qshaping",  # noqa: E731
                                                    mean_improvement(tasks, "qshaping"))
                            if "improvement over" in l and "mean over tasks" in l]
    vs_best, vs_td3 = claims({"Pendulum-v1": won, "Walker2d-v5": tie})  # a task nobody reached: not against it
    for line in (vs_best, vs_td3):
        assert "1 of the 2 task(s)" in line and "reproduced (at least as large)" in line
    assert "against sac, td3 |" in vs_best and "against td3 |" in vs_td3  # the baselines each mean is over
    for line in claims({"Pendulum-v1": won, "Hopper-v5": lost}):
        assert "+200.0%" in line and "1 of the 2 task(s)" in line and "**not reproduced**" in line
        assert "never reached the threshold on 1 task(s)" in line and "(Hopper-v5)" in line


def test_the_llm_reward_design_claim_is_measured_on_metaworld_and_not_called_reproduced_on_library_rewards():
    from qshaping.experiments.report import TaskResult, claims_table, mean_improvement

    x = np.array([5_000, 10_000])

    def curves(*peaks):
        return [Curve(0, x, x, np.array([0.0, p]), None) for p in peaks]

    tasks = {"door-close": TaskResult("door-close", 10_000, {"qshaping": curves(300.0), "eureka": curves(100.0)}),
             "Pendulum-v1": TaskResult("Pendulum-v1", 10_000, {"qshaping": curves(900.0), "eureka": curves(1.0)})}
    preset = tiny_preset()
    suites = {"door-close": "metaworld", "Pendulum-v1": "gymnasium"}
    row = lambda lines: next(l for l in lines if "LLM reward design" in l)  # noqa: E731
    mi = mean_improvement(tasks, "qshaping")
    llm = row(claims_table(preset, tasks, "qshaping", mi, suites, rd_rewards=["openai"]))
    assert "+200.0%" in llm and "1 MetaWorld task(s)" in llm and "**not reproduced** (smaller)" in llm  # Pendulum out
    lib = row(claims_table(preset, tasks, "qshaping", mi, suites, rd_rewards=["library"]))
    assert "+200.0%" in lib and "not tested as the paper made it" in lib and "reproduced (at least" not in lib
    # without suites both tasks count: a rival's peak near 0 rules the mean, so the median and the largest are shown
    both = row(claims_table(preset, tasks, "qshaping", mi, rd_rewards=["openai"]))
    assert "+45050.0%; median +45050.0%, largest +89900.0% on Pendulum-v1" in both and "2 task(s)" in both


def test_heuristic_terms_come_from_a_cells_configuration():
    from qshaping.experiments.report import heuristic_terms

    def cell(shaping):
        return json.dumps({"shaping": shaping})

    assert heuristic_terms(cell({"q_shaping": True, "policy_shaping": True})) == "Eq. 1 + Eq. 2"
    assert heuristic_terms(cell({"q_shaping": False, "policy_shaping": True})) == "Eq. 2"
    assert heuristic_terms(cell({"q_shaping": False, "policy_shaping": False})) == "no heuristic term"
    assert heuristic_terms(None) == "?"
