"""experiments/: build_results keeps the rows of runs whose folders are gone and regenerates the
tables of docs/results.md; snapshot_curve reads snapshot evaluations in env-step order."""
import csv
import json
import math
import os
import pathlib
import re

import numpy as np
import pytest

from experiments import build_results, snapshot_curve  # a broken import fails, not a skip


def _write(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_kept_rows_are_the_missing_runs_with_numbers_restored(tmp_path):
    path = tmp_path / "tj_easy_runs.csv"
    _write(path, [
        {"run": "magic_paper_floor_seed0", "method": "magic", "variant": "paper_floor", "seed": "0",
         "env_steps": "11368000", "deterministic_success": "0.91", "stochastic_blocked_success": "nan"},
        {"run": "commnet_paper_floor_seed0", "method": "commnet", "variant": "paper_floor", "seed": "0",
         "env_steps": "19264000", "deterministic_success": "0.956", "stochastic_blocked_success": ""},
    ])
    kept = build_results.kept_rows(str(path), [{"run": "magic_paper_floor_seed0"}])
    assert [r["run"] for r in kept] == ["commnet_paper_floor_seed0"]
    r = kept[0]
    assert r["seed"] == 0 and r["env_steps"] == 19264000 and r["deterministic_success"] == 0.956
    assert math.isnan(r["stochastic_blocked_success"]) and "_metrics" not in r


def test_kept_rows_of_a_missing_csv_is_empty(tmp_path):
    assert build_results.kept_rows(str(tmp_path / "none.csv"), []) == []


def test_kept_rows_go_into_the_headline_table(tmp_path):
    path = tmp_path / "pp5_runs.csv"
    _write(path, [{"run": f"magic_paper_seed{s}", "method": "magic", "variant": "paper", "seed": str(s),
                   "env_steps": "8000000", "train_wall_s": "1800", "final_train": "13.0",
                   "stochastic_steps": str(v), "deterministic_steps": str(v)} for s, v in enumerate((12.0, 14.0))])
    table = build_results.headline(build_results.kept_rows(str(path), []), build_results.PAPER_PP5, "steps")
    assert "| magic (paper) | 2 |" in table and "13.00 ± 1.00 (n=2)" in table


def _fake_run(path, spec, steps, wall, metric_values):
    path.mkdir(parents=True)
    (path / "run.json").write_text(json.dumps(spec))
    n = len(metric_values)
    _write(path / "metrics.csv", [
        {"update": i + 1, "global_step": steps * (i + 1) // n, "wall_time": wall * (i + 1) / n,
         "charts/episodes": 4, "charts/steps_taken": v, "charts/success": 0.5} for i, v in enumerate(metric_values)])


def test_a_curriculum_stage_counts_its_first_stage_in_the_headline_and_draws_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(build_results, "RUNS", str(tmp_path))
    monkeypatch.setattr(build_results, "DOCS", str(tmp_path / "docs"))
    first = tmp_path / "pp10_small" / "magic_mappo_seed0"
    _fake_run(first, {"env": "predator_prey_10", "env_options": {"dim": 10}}, 500_000, 2100, [30.0] * 40)
    _fake_run(tmp_path / "pp10_curriculum" / "magic_mappo_seed0",
              {"env": "predator_prey_10", "init_from": str(first)}, 1_500_000, 8700, [45.0] * 40)
    (row,) = build_results.collect("pp10_curriculum")
    assert row["init_from"] == "pp10_small/magic_mappo_seed0"
    assert row["init_env_steps"] == 500_000 and row["init_train_wall_s"] == 2100 and row["env_steps"] == 1_500_000
    line = build_results.headline([row], build_results.PAPER_PP10, "steps").splitlines()[2]
    # 0.5M + 1.5M env steps, 35 + 145 min
    assert line.startswith("| magic (mappo) | 1 | 2.00M | 180 min (first stage 35.00 min) |"), line
    png = build_results.plot("pp10_curriculum", [row])
    assert os.path.getsize(png) > 1000
    from magicgnn.runs import plotting
    figures = []
    monkeypatch.setattr(plotting, "save_figure", lambda fig, path, dpi: figures.append(fig) or path)
    build_results.plot("pp10_curriculum", [row])
    steps_axis = figures[0].axes[0]
    own, = [l for l in steps_axis.get_lines() if l.get_label() == "magic (mappo) n=1"]
    dotted, = [l for l in steps_axis.get_lines() if "first stage, pp10_small" in l.get_label()]
    assert dotted.get_linestyle() == ":"
    # the first stage up to its 0.5M env steps, then the run's own curve shifted by them
    assert dotted.get_xdata().max() <= 500_000 < own.get_xdata().min()
    assert own.get_xdata().max() == pytest.approx(2_000_000)
    assert set(np.round(dotted.get_ydata(), 6)) == {30.0} and set(np.round(own.get_ydata(), 6)) == {45.0}
    # the CSV keeps the first stage's figures for the page (no curves)
    csv_path = build_results.write_csv("pp10_curriculum", [row])
    (kept,) = build_results.kept_rows(csv_path, [])
    assert kept["init_env_steps"] == 500_000 and kept["init_from"] == "pp10_small/magic_mappo_seed0"
    assert build_results.headline([kept], build_results.PAPER_PP10, "steps").splitlines()[2] == line
    # the first stage trained on after the second started from it: init.json says from where
    second = tmp_path / "pp10_curriculum" / "magic_mappo_seed0"
    (second / "init.json").write_text(json.dumps(
        {"init_from": "pp10_small/magic_mappo_seed0", "global_step": 250_000, "wall_time": 1050.0}))
    (row,) = build_results.collect("pp10_curriculum")
    assert row["init_env_steps"] == 250_000 and row["init_train_wall_s"] == 1050.0
    assert row["_init_metrics"]["global_step"].max() == 250_000  # the curve up to then only
    # the source gone: the record still gives the figures; with no record either, a warning
    import shutil
    shutil.rmtree(first)
    (row,) = build_results.collect("pp10_curriculum")
    assert row["init_env_steps"] == 250_000 and "_init_metrics" not in row
    (second / "init.json").unlink()
    (row,) = build_results.collect("pp10_curriculum")
    assert "init_env_steps" not in row and row["init_from"] == "pp10_small/magic_mappo_seed0"
    assert "which is gone and no init.json says" in capsys.readouterr().err


def _snapshot(root, name, step, success, blocked):
    d = root / "magic_run" / name
    d.mkdir(parents=True)
    (d / "checkpoint.pt").write_bytes(b"")  # evaluate() reuses the eval.json beside it
    (d / "eval.json").write_text(json.dumps({
        "env": "traffic_junction_easy", "global_step": step, "deterministic": {"success": success, "steps_taken": 20.0},
        "efficiency_deterministic": {"blocked_success": blocked, "blocked_steps": 20.0}}))


def test_snapshot_points_are_in_env_step_order_and_tabled(tmp_path):
    # folder names (wall-clock times) need not sort like env steps
    _snapshot(tmp_path, "140000", 4_000_000, 0.94, 0.89)
    _snapshot(tmp_path, "090000", 2_000_000, 0.902, 0.884)
    pts = snapshot_curve.points(str(tmp_path / "magic_run"), episodes=10, num_envs=2)
    assert pts == [(2_000_000, 0.902, 0.884, "success"), (4_000_000, 0.94, 0.89, "success")]
    t = snapshot_curve.table("magic_run", pts)
    assert "| env steps | 2.0M | 4.0M |" in t and "| success | 90.2% | 94.0% |" in t
    assert "| success, messages blocked | 88.4% | 89.0% |" in t


def test_snapshot_curve_rejects_a_missing_root(tmp_path):
    with pytest.raises(SystemExit):
        snapshot_curve.main([str(tmp_path / "nope")])


def test_a_named_variant_of_a_method_gets_the_papers_number():
    assert build_results._paper_key("magic_hidden_head", build_results.PAPER_PP5) == "magic"
    assert build_results._paper_key("tarmac_ic3net", build_results.PAPER_PP5) == "tarmac_ic3net"
    assert build_results._paper_key("ic3net", build_results.PAPER_PP5) == "ic3net"
    assert build_results._paper_key("no_comm", build_results.PAPER_PP5) is None


def test_credit_leak_reports_handovers_and_the_per_slot_error(capsys):
    from experiments import credit_leak
    assert credit_leak.main(["--num-envs", "16", "--batches", "2"]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1].strip("|").split("|")
    handovers, agent_steps, worst = int(row[2]), int(row[3]), float(row[4])
    assert handovers > 0 and agent_steps > handovers
    assert worst > 1.0  # per-slot returns include a later car's penalties


def _tj_rows(path, blocked_det=(0.90, 0.40)):
    _write(path, [{"run": f"{m}_paper_floor_seed0", "method": m, "variant": "paper_floor", "seed": "0",
                   "env": "traffic_junction_easy", "metric": "charts/success", "env_steps": "1000000",
                   "updates": "10", "train_wall_s": "1800", "final_train": "0.5", "final_train_success": "0.5",
                   "final_train_steps": "20", "stochastic_success": "0.6", "deterministic_success": "0.9",
                   "deterministic_blocked_success": str(b), "stochastic_blocked_success": "0.3",
                   "stochastic_density": "1.0"} for m, b in zip(("magic", "commnet"), blocked_det)])


PAGE_TEXT = """# page
before
<!-- build_results {kind} tj_runs.csv -->
| stale | table |
<!-- /build_results -->
after
"""


def test_render_page_regenerates_only_the_marked_tables(tmp_path):
    _tj_rows(tmp_path / "tj_runs.csv")
    text, n = build_results.render_page(PAGE_TEXT.format(kind="headline"), str(tmp_path))
    assert n == 1 and "stale" not in text
    assert text.startswith("# page\nbefore\n<!-- build_results headline tj_runs.csv -->\n| method (variant) |")
    assert text.endswith("<!-- /build_results -->\nafter\n")
    assert "| magic (paper_floor) | 1 |" in text and "90.00 %" in text and "99.9 ± 0.1 %" in text
    again, _ = build_results.render_page(text, str(tmp_path))
    assert again == text  # regenerating a generated page changes nothing


def test_blocked_table_shows_success_with_and_without_messages(tmp_path):
    _tj_rows(tmp_path / "tj_runs.csv", blocked_det=(0.25, 0.40))
    text, _ = build_results.render_page(PAGE_TEXT.format(kind="blocked"), str(tmp_path))
    rows = [l for l in text.splitlines() if l.startswith("| magic") or l.startswith("| commnet")]
    assert rows[0].startswith("| magic (paper_floor) | 1 | 1.00M | 90.00 % | 25.00 % | 60.00 % | 30.00 % |")
    assert rows[1].startswith("| commnet (paper_floor) | 1 | 1.00M | 90.00 % | 40.00 % |")


def test_table4_ranks_methods_by_mean_efficiency_within_a_variant():
    def row(m, v, seed, eff, wall=900.0):
        return {"method": m, "variant": v, "seed": seed, "env_steps": 2e6, "train_wall_s": wall,
                "stochastic_density": 0.5, "stochastic_steps": 10.0, "stochastic_blocked_steps": 10 + eff / 2,
                "stochastic_improvement": eff / 2, "stochastic_efficiency": eff}
    rows = [row("magic", "paper", 0, 1.0), row("magic", "paper", 1, 3.0),  # mean 2
            row("commnet", "paper", 0, 10.0), row("commnet", "paper", 1, 8.0),  # mean 9
            row("ic3net", "paper", 0, float("nan")),  # no finite efficiency: ranked last
            row("magic", "a2c", 0, 0.5, wall=210.0)]  # another variant ranks on its own
    lines = {l.split(" |")[0][2:]: [c.strip() for c in l.split("|")[1:-1]]
             for l in build_results.table4(rows).splitlines()[2:]}
    assert lines["magic (paper)"][1:4] == ["2", "2.00 ± 0.00 (n=2)M", "15.00 ± 0.00 (n=2) min"]
    assert lines["magic (paper)"][8:10] == ["2.00 ± 1.00 (n=2)", "2"]
    assert lines["commnet (paper)"][8:10] == ["9.00 ± 1.00 (n=2)", "1"]
    assert lines["ic3net (paper)"][8:10] == ["-", "3"]
    assert lines["magic (a2c)"][3] == "3.50 min" and lines["magic (a2c)"][9] == "1"
    assert lines["magic (paper)"][10] == "0.644 / 8.504 / 7.562 / 11.743"


def test_render_page_names_a_bad_block(tmp_path):
    _tj_rows(tmp_path / "tj_runs.csv")
    with pytest.raises(ValueError, match="'nonsense'"):
        build_results.render_page(PAGE_TEXT.format(kind="nonsense"), str(tmp_path))
    with pytest.raises(ValueError, match="missing.csv"):
        build_results.render_page(PAGE_TEXT.format(kind="headline").replace("tj_runs", "missing"), str(tmp_path))


def test_write_page_rewrites_in_place_and_keeps_the_mode(tmp_path):
    _tj_rows(tmp_path / "tj_runs.csv")
    page = tmp_path / "results.md"
    page.write_text(PAGE_TEXT.format(kind="headline"))
    os.chmod(page, 0o644)
    assert build_results.write_page(str(page), str(tmp_path)) == 1
    assert "stale" not in page.read_text() and (os.stat(page).st_mode & 0o777) == 0o644
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".tmp"] == []


def test_results_page_tables_are_the_generated_ones_and_the_page_is_short():
    """docs/results.md's tables are what `build_results.py --page-only` writes from the committed
    CSVs (rerun it after changing a CSV), and the page stays a results page (issue 20: <= 400 lines)."""
    root = pathlib.Path(build_results.DOCS)
    text = (root / "results.md").read_text(encoding="utf-8")
    new, n = build_results.render_page(text, str(root / "results"))
    assert n >= 6  # PP-5, TJ easy, TJ medium, PP-10, soccer, Table 4
    assert new == text, "docs/results.md is out of date: run python -m experiments.build_results --page-only"
    assert len(text.splitlines()) <= 400
    notes = (root / "results" / "notes.md").read_text(encoding="utf-8")
    new, n = build_results.render_page(notes, str(root / "results"))
    assert n >= 1 and new == notes, "docs/results/notes.md is out of date: run python -m experiments.build_results --page-only"


def _github_anchors(markdown: str) -> set:
    """The anchors GitHub gives a page's headings: lower case, punctuation other than '-' and '_'
    dropped, spaces to '-', a repeated anchor suffixed -1, -2, ...; headings in code fences skipped."""
    anchors, counts, fenced = set(), {}, False
    for line in markdown.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        m = None if fenced else re.match(r"#{1,6} +(.+?) *#*$", line)
        if m:
            base = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
            k = counts.get(base, 0)
            counts[base] = k + 1
            anchors.add(f"{base}-{k}" if k else base)
    return anchors


def test_results_summary_has_short_cells_and_its_section_links_resolve():
    """Issue 45: the summary of docs/results.md is one short row per experiment (every cell
    <= 120 characters) that links to its section; every #anchor link on the page, and every link
    into notes.md, names a heading that exists."""
    root = pathlib.Path(build_results.DOCS)
    text = (root / "results.md").read_text(encoding="utf-8")
    notes = (root / "results" / "notes.md").read_text(encoding="utf-8")
    lines = text.splitlines()
    start = lines.index("## Summary")
    table = []
    for line in lines[start + 1:]:
        if line.startswith("|"):
            table.append(line)
        elif table:
            break
    assert table[0].startswith("| experiment | paper | ours | met? | details |") and len(table) >= 12
    for row in table:
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", row.strip())[1:-1]]
        assert len(cells) == 5, row
        long = [c for c in cells if len(c) > 120]
        assert not long, f"summary cells over 120 characters: {long}"
    for row in table[2:]:
        assert re.search(r"\]\(#[^)]+\)", row.split("|")[-2]), f"no section link: {row[:60]}"
    anchors, note_anchors = _github_anchors(text), _github_anchors(notes)
    links = re.findall(r"\]\(#([^)\s]+)\)", text)
    assert len(links) >= 12
    assert [a for a in links if a not in anchors] == []
    into_notes = re.findall(r"\]\(results/notes\.md#([^)\s]+)\)", text)
    assert into_notes and [a for a in into_notes if a not in note_anchors] == []
    back = re.findall(r"\]\(\.\./results\.md#([^)\s]+)\)", notes)
    assert [a for a in back if a not in anchors] == []
    assert [a for a in re.findall(r"\]\(#([^)\s]+)\)", notes) if a not in note_anchors] == []


def test_soccer_transfer_evaluates_one_policy_on_other_settings_and_tables_it(tmp_path, capsys):
    """The transfer script builds the run's policy, evaluates it on the simulator's v0 and
    calibrated settings (grf_3v2 needs gfootball and is left out here), records end reasons
    that sum to one, and tables and plots the file it wrote."""
    from magicgnn import cli
    from experiments import soccer_transfer

    run = str(tmp_path / "soccer_run")
    assert cli.main(["train", "soccer_3v2", "--policy", "commnet", "--policy-opt", "hidden_size=16",
                     "--num-envs", "4", "--rollout-steps", "10", "--total-steps", "80",
                     "--no-progress", "--run-dir", run, "--set", "tensorboard=false"]) == 0
    out = str(tmp_path / "transfer.json")
    assert soccer_transfer.main(["eval", run, "--envs", "v0", "calibrated", "--episodes", "4",
                                 "--num-envs", "2", "--out", out]) == 0
    rows = json.load(open(out))["rows"]
    assert [r["env"] for r in rows] == ["soccer_3v2", "soccer_3v2"] and rows[0]["trained_on"] == "soccer_3v2"
    assert rows[0]["env_options"] == {} and rows[1]["env_options"]["ball_deceleration"] == 0.0005
    for r in rows:
        assert r["stochastic"]["n"] == 4 and 0 <= r["stochastic"]["success"] <= 1
        assert math.isclose(sum(r["stochastic"]["end_share"].values()), 1.0)
    text = soccer_transfer.table([out])
    assert "soccer_3v2 (v0)" in text and "soccer_3v2 (calibrated)" in text
    png = str(tmp_path / "fig.png")
    assert soccer_transfer.main(["plot", "--sim", run, "--grf", run, "--evals", out, "--out", png]) == 0
    assert os.path.getsize(png) > 1000


def test_fig4_episodes_split_at_the_first_capture_and_align_on_it():
    """experiments/heatmap.py's bookkeeping: the capturing step's graphs count as "before" (they
    were drawn before anyone was on the prey), k = 0 is the next step, an episode without a
    capture is only counted, and the one-episode panels take the first episode with enough
    steps on both sides."""
    from experiments.heatmap import _Episodes

    ep = _Episodes(B=2, R=1, N=2, min_steps=2)
    full, empty = np.ones((1, 2, 2, 2)), np.zeros((1, 2, 2, 2))  # [R, B, N, N] per step
    # env 0: complete graphs for 3 steps, the prey reached in step index 2, then 2 empty steps
    # env 1: no capture in its 5 steps
    for t in range(5):
        g = (full if t < 3 else empty).copy()
        ep.step(g, reached=np.array([t >= 2, False]), done=np.array([t == 4, t == 4]),
                distance=np.array([10.0 - t, 7.0]))
    assert (ep.captured, ep.missed) == (1, 1)
    # the searchers' distance at the start of each step, aligned the same way (env 1: no capture)
    assert ep.approach == {-3: [10.0], -2: [9.0], -1: [8.0], 0: [7.0], 1: [6.0]}
    assert ep.steps == {"before": 3, "after": 2}
    assert np.all(ep.sums["before"] == 3) and np.all(ep.sums["after"] == 0)
    assert sorted(ep.aligned) == [-3, -2, -1, 0, 1]
    assert ep.aligned[-1] == [1.0] and ep.aligned[0] == [0.0]
    assert ep.split == [(1.0, 0.0)]
    g, first = ep.example
    assert first == 3 and g.shape == (5, 1, 2, 2)
    assert ep.graphs == [[], []] and ep.distances == [[], []] and list(ep.first) == [-1, -1]


def test_fig4_script_draws_and_tables_a_shipped_model(tmp_path, capsys):
    from experiments import heatmap

    png, table = str(tmp_path / "fig4.png"), str(tmp_path / "fig4.csv")
    models = pathlib.Path(__file__).resolve().parents[1] / "models"
    assert heatmap.main([str(models / "pp5_magic"), png, "--episodes", "6", "--num-envs", "3",
                         "--csv", table]) == 0
    assert os.path.getsize(png) > 1000
    with open(table, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and {"step_from_first_capture", "episodes", "density_mean", "distance_mean",
                     "distance_blocked_mean"} <= set(rows[0])
    # a row per step of either pass (a cell is empty where that pass has no episode or nobody
    # was searching); a distance on the 10x10 grid is at most 18
    assert all(0.0 <= float(r["density_mean"]) <= 1.0 for r in rows if r["density_mean"])
    for column in ("distance_mean", "distance_blocked_mean"):
        assert any(r[column] for r in rows)
        assert all(0.0 <= float(r[column]) <= 18 for r in rows if r[column])
    assert all((int(r["distance_blocked_episodes"]) > 0) == bool(r["distance_blocked_mean"])
               for r in rows)
    out = capsys.readouterr().out
    assert "after - before" in out and "messages blocked: mean distance to the prey" in out
    with pytest.raises(SystemExit, match="Predator-Prey"):
        heatmap.main([str(models / "tj_easy_magic"), png, "--episodes", "2", "--num-envs", "2"])


_FAKE_TRAINER = """
import os, signal, sys, time
path = sys.argv[1]
def save(signum, frame):  # the real trainer: finish the update, write the checkpoint, exit 0
    open(os.path.join(path, "checkpoint.pt"), "w").close()
    sys.exit(0)
signal.signal(signal.SIGTERM, save)
with open(os.path.join(path, "metrics.csv"), "w") as f:
    f.write("wall_time\\n12.5\\n")
open(os.path.join(path, "started"), "w").close()
time.sleep(120)
"""


def test_an_interrupted_reproduce_checkpoints_its_trainings_and_records_their_sessions(
        tmp_path, monkeypatch, capsys):
    import signal
    import sys
    import threading
    import time

    from experiments import reproduce
    monkeypatch.setattr(reproduce, "RUNS", str(tmp_path))
    monkeypatch.setattr(reproduce, "train_command",
                        lambda e, method, variant, seed, path, budget_s:
                        [sys.executable, "-c", _FAKE_TRAINER, path])
    folders = [tmp_path / "pp5" / f"{m}_paper_seed0" for m in ("magic", "commnet")]

    def interrupt():  # SIGTERM to this process once both trainers run, as `kill PID` would
        deadline = time.time() + 60
        while not all((f / "started").exists() for f in folders) and time.time() < deadline:
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=interrupt, daemon=True).start()
    t0 = time.time()
    rc = reproduce.main(["pp5", "--methods", "magic", "commnet", "--seeds", "0",
                         "--variant", "paper", "--jobs", "2", "--budget-min", "30"])
    assert rc == 128 + signal.SIGTERM
    assert time.time() - t0 < 60  # the trainers were stopped, not waited out
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is put back
    for f in folders:
        assert (f / "checkpoint.pt").exists()  # the signal reached the trainer itself
        (line,) = (f / "sessions.jsonl").read_text().splitlines()
        rec = json.loads(line)
        assert rec["stopped_by"] == "SIGTERM" and rec["rc"] == 0
        assert rec["trainer_wall_time_s"] == 12.5
    assert "SIGTERM: stopping 2 training(s)" in capsys.readouterr().out


def test_a_trainer_past_its_time_limit_gets_one_sigterm_and_checkpoints(tmp_path, monkeypatch):
    import sys

    from experiments import reproduce
    monkeypatch.setattr(reproduce, "RUNS", str(tmp_path))
    monkeypatch.setattr(reproduce, "STARTUP_S", -115)  # the safety net at 2 s, not budget + 115 s
    monkeypatch.setattr(reproduce, "train_command",
                        lambda e, method, variant, seed, path, budget_s:
                        [sys.executable, "-c", _FAKE_TRAINER, path])
    rc = reproduce.main(["pp5", "--methods", "magic", "--seeds", "0", "--variant", "paper",
                         "--budget-min", "0.45"])  # 27 s: 14.5 s left after the fake's 12.5
    assert rc == 0
    f = tmp_path / "pp5" / "magic_paper_seed0"
    assert (f / "checkpoint.pt").exists()
    (line,) = (f / "sessions.jsonl").read_text().splitlines()
    rec = json.loads(line)
    assert rec["rc"] == 0 and "stopped_by" not in rec and rec["elapsed_s"] < 30


def test_a_deadline_past_midnight_is_tomorrows_and_a_bad_one_names_the_flag():
    import datetime as dt

    from experiments.reproduce import parse_deadline
    evening = dt.datetime(2026, 12, 23, 22, 10)
    assert parse_deadline("00:45", evening) == dt.datetime(2026, 12, 24, 0, 45).timestamp()
    assert parse_deadline("23:30", evening) == dt.datetime(2026, 12, 23, 23, 30).timestamp()
    assert parse_deadline("22:10", evening) == dt.datetime(2026, 12, 24, 22, 10).timestamp()
    for bad in ("25:00", "noon", "1:2:3"):
        with pytest.raises(SystemExit, match="--deadline: expected a wall-clock time HH:MM"):
            parse_deadline(bad, evening)


def test_every_curriculum_stage_starts_from_an_experiment_with_its_methods_and_observations(monkeypatch):
    from experiments import reproduce

    def observation(e):  # the environment option, from the experiment or its variant
        args = reproduce.VARIANTS[e.variant]
        given = [a.split("=", 1)[1] for a in args if a.startswith("observation=")]
        return e.env_opts.get("observation", given[0] if given else "one_hot")

    for name, e in reproduce.EXPERIMENTS.items():
        reproduce.check_stages(name, list(e.methods))  # the chain ends; same methods and options
        while e.init_from:
            earlier = reproduce.EXPERIMENTS[e.init_from]
            # the same networks (training settings may differ by stage) on the same task
            assert all(reproduce._network(earlier.methods[m]) == reproduce._network(e.methods[m])
                       for m in e.methods) and e.env == earlier.env
            # the weights carry over only where the observation size does not change
            assert observation(e) == observation(earlier)
            e = earlier
    staged = reproduce.Experiment("predator_prey_10", 60, {"magic": reproduce.Method("magic")}, init_from="b")
    monkeypatch.setitem(reproduce.EXPERIMENTS, "a", staged)
    monkeypatch.setitem(reproduce.EXPERIMENTS, "b", reproduce.Experiment(
        "predator_prey_10", 60, {"magic": reproduce.Method("magic", {"rounds": 1})}, init_from="a"))
    with pytest.raises(SystemExit, match="a: method 'magic' is not the same in its earlier stage b"):
        reproduce.check_stages("a", ["magic"])
    # a gradient estimator is not part of the network: a later stage may switch it
    monkeypatch.setitem(reproduce.EXPERIMENTS, "b", reproduce.Experiment(
        "predator_prey_10", 60, {"magic": reproduce.Method("magic", {"edge_gradient": "reinforce"})}))
    reproduce.check_stages("a", ["magic"])
    monkeypatch.setitem(reproduce.EXPERIMENTS, "b", reproduce.Experiment(
        "predator_prey_10", 60, {"magic": reproduce.Method("magic")}, init_from="a"))
    with pytest.raises(SystemExit, match="b: init_from 'a' is a cycle"):
        reproduce.check_stages("a", ["magic"])
    monkeypatch.setitem(reproduce.EXPERIMENTS, "b", reproduce.Experiment(
        "predator_prey_10", 60, {"magic": reproduce.Method("magic")}, init_from="nowhere"))
    with pytest.raises(SystemExit, match="b: init_from 'nowhere' is not an experiment"):
        reproduce.check_stages("a", ["magic"])


_FAKE_STAGE = """
import os, sys
path, budget, rc = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
with open(os.path.join(os.path.dirname(os.path.dirname(path)), "order.txt"), "a") as f:
    f.write(path + "\\n")
if rc == 0:  # the budget spent, as the trainer would leave it
    with open(os.path.join(path, "metrics.csv"), "w") as f:
        f.write("global_step,wall_time\\n1280,%s\\n" % budget)
    open(os.path.join(path, "checkpoint.pt"), "w").close()
sys.exit(rc)
"""


@pytest.mark.parametrize("first_stage_rc", [0, 1])
def test_a_curriculum_stage_starts_from_its_finished_first_stage_or_not_at_all(
        tmp_path, monkeypatch, capsys, first_stage_rc):
    import sys

    from experiments import reproduce
    monkeypatch.setattr(reproduce, "RUNS", str(tmp_path))
    commands, real = {}, reproduce.train_command
    first = str(tmp_path / "pp10_small" / "magic_mappo_seed0")
    second = str(tmp_path / "pp10_curriculum" / "magic_mappo_seed0")
    first_done_before_second = []

    def fake(e, method, variant, seed, path, budget_s):
        commands[path] = real(e, method, variant, seed, path, budget_s)
        if path == second:
            first_done_before_second.append(os.path.isfile(os.path.join(first, "checkpoint.pt")))
        rc = first_stage_rc if "pp10_small" in path else 0
        return [sys.executable, "-c", _FAKE_STAGE, path, str(budget_s), str(rc)]

    monkeypatch.setattr(reproduce, "train_command", fake)
    rc = reproduce.main(["pp10_curriculum", "--methods", "magic", "--seeds", "0", "--jobs", "2",
                         "--budget-min", "1"])
    assert rc == 0
    order = (tmp_path / "order.txt").read_text().split()
    # the first stage with its own budget (35 min) and 10x10 grid
    cmd = commands[first]
    assert cmd[cmd.index("--time-limit") + 1] == "2100" and "dim=10" in cmd
    assert "--init-from" not in cmd
    if first_stage_rc == 0:
        # the second waited for the first's checkpoint, though --jobs 2 left it a slot
        assert order == [first, second] and first_done_before_second == [True]
        cmd = commands[second]
        assert cmd[cmd.index("--init-from") + 1] == first
        assert cmd[cmd.index("--time-limit") + 1] == "60" and "dim=10" not in cmd
        # what the weights had behind them is kept with the second stage
        rec = json.loads((tmp_path / "pp10_curriculum" / "magic_mappo_seed0" / "init.json").read_text())
        assert rec == {"init_from": "pp10_small/magic_mappo_seed0", "global_step": 1280.0, "wall_time": 2100.0}
        # once started, the second stage no longer needs the first: gone, it is not retrained
        import shutil
        shutil.rmtree(first)
        reproduce.main(["pp10_curriculum", "--methods", "magic", "--seeds", "0", "--budget-min", "2"])
        assert (tmp_path / "order.txt").read_text().split() == [first, second, second]
    else:  # a crashed first stage: tried once, then nothing to start the second from
        assert order == [first] and first_done_before_second == []
        out = capsys.readouterr().out
        assert "skip  pp10_curriculum/magic_mappo_seed0: not started" in out and "(rc 1, see" in out


def test_pareto_points_are_mean_and_standard_error_per_method(tmp_path):
    from experiments import pareto

    path = tmp_path / "runs.csv"
    path.write_text("run,method,stochastic_density,stochastic_improvement\n"
                    "a0,a,0.2,1.0\na1,a,0.4,3.0\nb0,b,1.0,4.0\nc0,c,,2.0\n")
    pts = pareto.points([str(path)])
    assert set(pts) == {"a", "b"}  # c has no density
    d, dse, imp, ise, n = pts["a"]
    assert (d, imp, n) == (pytest.approx(0.3), pytest.approx(2.0), 2)
    assert dse == pytest.approx(0.1) and ise == pytest.approx(1.0)  # std / sqrt(2)
    assert math.isnan(pts["b"][1])
    out = pareto.plot(pts, str(tmp_path / "p.png"), "t")
    assert os.path.getsize(out) > 0
    # the same method in a second experiment's CSV is a point of its own, named by that experiment
    later = tmp_path / "later_runs.csv"
    later.write_text("run,method,stochastic_density,stochastic_improvement\na0,a,0.1,2.5\n")
    both = pareto.points([str(path), str(later)])
    assert set(both) == {"a [runs]", "a [later]", "b"}
    assert both["a [later]"][0] == pytest.approx(0.1) and both["a [runs]"][4] == 2


def test_a_run_at_its_step_cap_is_done_though_time_is_left(tmp_path, monkeypatch):
    # pp5_top2 is capped by env steps: a run the trainer ended there is not started again
    from experiments import reproduce
    monkeypatch.setattr(reproduce, "RUNS", str(tmp_path))
    job = reproduce.Job("pp5_top2", reproduce.EXPERIMENTS["pp5_top2"], "magic_top2",
                        "paper_entdecay_lrdecay", 0, 3600)
    os.makedirs(job.path)
    _write(os.path.join(job.path, "metrics.csv"), [{"global_step": 8_000_000, "wall_time": 1600}])
    assert not job.done() and not job.complete()
    _write(os.path.join(job.path, "metrics.csv"), [{"global_step": 9_000_000, "wall_time": 1617}])
    assert job.done() and job.complete() and job.remaining() > 1900


def test_a_resumed_run_takes_the_experiments_current_step_cap(tmp_path):
    from experiments import reproduce
    e = reproduce.EXPERIMENTS["soccer_teacher"]
    run = tmp_path / "run"
    run.mkdir()
    fresh = reproduce.train_command(e, "magic_teacher", e.variant, 0, str(run), e.budget_s)
    assert fresh[fresh.index("--total-steps") + 1] == "16000000"
    assert 'teacher="soccer_run_and_shoot"' in " ".join(fresh)
    (run / "checkpoint.pt").write_bytes(b"")
    resumed = reproduce.train_command(e, "magic_teacher", e.variant, 0, str(run), e.budget_s)
    assert "--resume" in resumed and resumed[resumed.index("--total-steps") + 1] == "16000000"
    uncapped = reproduce.train_command(reproduce.EXPERIMENTS["soccer"], "magic", "a2c", 0, str(run), 60)
    assert "--total-steps" not in uncapped
