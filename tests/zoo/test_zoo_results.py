"""The CPU ranking benchmark's command (``benchmarks/zoo_results.py``) end to end on the tiny tree:
two seeds of one row trained for a few iterations, the untrained row, the label bound, the JSON
schema docs/results/cpu-benchmark.json promises, the generated markdown and plots, and resuming
(a stored unit is not run again; ``--max-minutes`` stops after a unit; a unit of another recipe is
never reported as this one)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "zoo_results.py"
TINY = ["--set", "data.scale=0.125", "--set", "train.max_iters=4", "--set", "train.log_every=1",
        "--set", "train.warmup_iters=0", "--set", "train.lr_steps=[]", "--set", "train.batch_size=2"]  # fmt: skip


def launch(tiny_tree: Path, tiny_shards: Path, out: Path, docs: Path, *extra: str,
           row: str = "ggcnn2") -> subprocess.CompletedProcess[str]:  # fmt: skip
    cmd = [sys.executable, str(SCRIPT), "--root", str(tiny_tree), "--shards", str(tiny_shards), "--out", str(out),
           "--docs", str(docs), "--train-scenes", "0", "--test-scenes", "1", "--rows", row,
           *TINY, *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})


def reported(docs: Path, key: str) -> dict[str, Any]:
    """Row ``key`` of the report in ``docs`` (the report lists every row of the benchmark)."""
    data = json.loads((docs / "results" / "cpu-benchmark.json").read_text())
    return next(r for r in data["rows"] if r["key"] == key)


def run(tiny_tree: Path, tiny_shards: Path, out: Path, docs: Path, *extra: str) -> str:
    done = launch(tiny_tree, tiny_shards, out, docs, *extra)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def test_zoo_results_writes_the_schema_and_resumes(tiny_tree: Path, tiny_shards: Path, tmp_path: Path) -> None:
    out, docs = tmp_path / "run", tmp_path / "docs"
    first = run(tiny_tree, tiny_shards, out, docs, "--seeds", "0", "1", "--max-minutes", "0")
    assert "stopped after" in first  # one unit (the untrained row), then the budget stops it
    units = docs / "results" / "units"  # the default: beside the report, kept in git
    assert (units / "ggcnn2" / "untrained.json").is_file()
    assert not (units / "ggcnn2" / "seed0.json").exists()

    second = run(tiny_tree, tiny_shards, out, docs, "--seeds", "0", "1")
    assert "untrained" not in second.split("label upper bound")[1].split("wrote")[0]  # stored: not run again
    assert second.count("training") == 2

    data = json.loads((docs / "results" / "cpu-benchmark.json").read_text())
    assert set(data) >= {"benchmark", "label_upper_bound", "rows"}
    assert data["benchmark"]["test_seen"]["views"] > 0 and data["benchmark"]["train"]["labels"] > 0
    assert data["benchmark"]["commands"]
    assert data["label_upper_bound"]["AP"] > 0
    assert [r["key"] for r in data["rows"] if r["seeds"]] == ["ggcnn2"]  # the others: listed, not measured
    row = reported(docs, "ggcnn2")
    assert row["recipe"] == "cpu_ggcnn2" and row["seeds"] == [0, 1] and row["iterations"] == 4
    for key in ("AP", "AP0.8", "AP0.4", "train_seconds"):
        assert len(row[key]) == 2, key
    assert all(0 <= ap <= 100 for ap in row["AP"])
    assert row["untrained_AP"] is not None
    assert (docs / "results" / "loss-ggcnn2.png").stat().st_size > 1000
    assert (docs / "results" / "predictions.png").stat().st_size > 1000
    markdown = (docs / "results.md").read_text()
    assert "| GG-CNN2 | `cpu_ggcnn2` |" in markdown and "27.45" in markdown  # ours beside the paper's
    assert "## Reading" in markdown and "Table II" in markdown
    assert "Above its untrained self" in markdown and f"{min(row['AP']):.2f} vs {row['untrained_AP']:.2f}" in markdown

    third = run(tiny_tree, tiny_shards, out, docs, "--seeds", "0", "1")
    assert "training" not in third  # everything stored

    # another recipe (here one more iteration): stored units and run folders of the old one are set
    # aside, never reused or reported as the new one
    fourth = run(tiny_tree, tiny_shards, out, docs, "--seeds", "0", "--set", "train.max_iters=5")
    assert fourth.count("training") == 1 and "moved to" in fourth
    five = reported(docs, "ggcnn2")
    assert five["iterations"] == 5 and five["seeds"] == [0]
    aside = [p.name for p in (units / "ggcnn2").iterdir()]
    assert any(name.startswith("seed0.") and name != "seed0.json" for name in aside), aside
    assert any(p.name.startswith("seed0.") for p in (out / "runs" / "cpu_ggcnn2").iterdir())

    # a report for yet another recipe shows none of the stored units (they are not its results)
    fifth = run(tiny_tree, tiny_shards, out, docs, "--seeds", "0", "--set", "train.max_iters=6", "--report")
    assert "training" not in fifth and "left out of the report" in fifth
    row = reported(docs, "ggcnn2")
    assert row["seeds"] == [] and row["untrained_AP"] is None

    # another machine: the run folder (weights, predictions) is gone, the units in docs are not
    picture = (docs / "results" / "predictions.png").read_bytes()
    shutil.rmtree(out)
    elsewhere = run(tiny_tree, tiny_shards, out, docs, "--seeds", "0", "--set", "train.max_iters=5")
    assert "training" not in elsewhere
    assert (docs / "results" / "predictions.png").read_bytes() == picture  # kept: it shows the same unit
    assert "## Predictions beside labels" in (docs / "results.md").read_text()
    again = reported(docs, "ggcnn2")
    assert again["AP"] == five["AP"] and again["seeds"] == [0]

    # units of other data are refused, not mixed in
    counts = json.loads((units / "dataset.json").read_text())
    (units / "dataset.json").write_text(json.dumps({**counts, "train": {**counts["train"], "labels": 1}}))
    refused = launch(tiny_tree, tiny_shards, out, docs, "--seeds", "0", "--set", "train.max_iters=5")
    assert refused.returncode == 2 and "measured on other data" in refused.stderr
    (units / "dataset.json").write_text(json.dumps(counts))


def test_zoo_results_scores_the_kept_checkpoints_of_dgcan(tiny_tree: Path, tiny_shards: Path, tmp_path: Path) -> None:
    out, docs = tmp_path / "run", tmp_path / "docs"
    args = ("--seeds", "0", "--set", "train.checkpoint_every=2")
    done = launch(tiny_tree, tiny_shards, out, docs, *args, row="dgcan")
    assert done.returncode == 0, done.stdout + done.stderr
    curve = json.loads((docs / "results" / "units" / "dgcan" / "seed0-checkpoints.json").read_text())
    assert [p["step"] for p in curve["points"]] == [2]  # step 4 is the final weights: the unit itself
    row = reported(docs, "dgcan")
    assert [p["step"] for p in row["AP_by_iteration"]] == [2, 4]
    assert row["AP_by_iteration"][-1]["AP"] == row["AP"]
    markdown = (docs / "results.md").read_text()
    assert "## AP against training iterations" in markdown and "| DGCAN (cpu): iteration | seed 0 | mean |" in markdown
    assert "from iteration 2 to 4" in markdown or ("DGCAN (cpu) mean AP" in markdown and ": reached" in markdown)

    again = launch(tiny_tree, tiny_shards, out, docs, *args, row="dgcan")
    assert again.returncode == 0 and "checkpoints" not in again.stdout.split("label upper bound")[1]  # stored

    # a part of the benchmark (another row, another seed) measures only its units but reports them all,
    # and leaves the picture on DGCAN's first seed, whichever docs folder it writes
    shown = json.loads((docs / "results" / "predictions.json").read_text())
    assert (shown["key"], shown["seed"]) == ("dgcan", 0)
    for part_docs in (docs, tmp_path / "part-docs"):
        part = launch(tiny_tree, tiny_shards, out, part_docs, "--set", "train.checkpoint_every=2", "--seeds", "1",
                      "--units", str(docs / "results" / "units"))
        assert part.returncode == 0, part.stdout + part.stderr
        assert reported(part_docs, "ggcnn2")["seeds"] == [1] and reported(part_docs, "dgcan")["seeds"] == [0]
        assert json.loads((part_docs / "results" / "predictions.json").read_text()) == shown
        assert "`dgcan` seed 0, scene 1" in (part_docs / "results.md").read_text()
    assert json.loads((docs / "results" / "predictions.json").read_text()) == shown

    # another machine: no run folders, the stored curve is still reported; a missing one is said so
    shutil.rmtree(out)
    (docs / "results" / "units" / "dgcan" / "seed0-checkpoints.json").unlink()
    elsewhere = launch(tiny_tree, tiny_shards, out, docs, *args, row="dgcan")
    assert elsewhere.returncode == 0, elsewhere.stderr
    assert "its AP against iterations is not measured here" in elsewhere.stdout
    assert reported(docs, "dgcan")["AP_by_iteration"] is None


def import_script() -> Any:
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        import zoo_results
    finally:
        sys.path.remove(str(SCRIPT.parent))
    return zoo_results


def test_the_label_bound_writes_a_folder_of_its_own(tiny_tree: Path, tiny_shards: Path, tmp_path: Path) -> None:
    # two parts of the benchmark started side by side both score the labels: neither may write or
    # delete the other's submission (one such run crashed on a file the other had removed)
    zoo_results = import_script()
    out, units = tmp_path / "run", tmp_path / "units"
    other = out / "predictions" / "labels"
    other.mkdir(parents=True)
    (other / "half-written.npy").write_bytes(b"another process's")
    bound = zoo_results.label_bound(out, units, tiny_tree, tiny_shards, "realsense", [1], 1)
    assert bound["AP"] > 0 and json.loads((units / "labels.json").read_text()) == bound
    assert (other / "half-written.npy").read_bytes() == b"another process's"
    assert sorted(p.name for p in (out / "predictions").iterdir()) == ["labels"]  # its own folder is gone


def test_the_untrained_unit_predicts_into_a_folder_of_its_own(tiny_tree: Path, tiny_shards: Path,
                                                              tmp_path: Path) -> None:  # fmt: skip
    # two parts of one row (seed 0 here, seed 1 there) both score the untrained weights first
    out, docs = tmp_path / "run", tmp_path / "docs"
    other = out / "predictions" / "ggcnn2" / "untrained"
    other.mkdir(parents=True)
    (other / "half-written.npy").write_bytes(b"another process's")
    first = run(tiny_tree, tiny_shards, out, docs, "--seeds", "0", "--max-minutes", "0")
    assert "ggcnn2 untrained: AP" in first
    assert (other / "half-written.npy").read_bytes() == b"another process's"
    assert sorted(p.name for p in (out / "predictions" / "ggcnn2").iterdir()) == ["untrained"]


def test_what_bounds_reads_the_schedule_from_the_measured_curve() -> None:
    zoo_results = import_script()
    schedule = {"lr_steps": [750], "lr_gamma": 0.1, "full_iterations": 64500}
    rising = {"AP_by_iteration": [{"step": 500, "AP": [3.0, 4.0]}, {"step": 750, "AP": [16.0, 17.0]},
                                  {"step": 1000, "AP": [17.0, 18.0]}],
              "loss_flattened": [False, False], "train_seconds": [3000.0, 3000.0]}  # fmt: skip
    text = zoo_results.what_bounds(rising, 85.0, schedule)
    assert "3.50 → 16.50 from iteration 500 to 750; 16.50 → 17.50 from iteration 750 to 1000 (the learning " \
           "rate ×0.1 at 750)" in text  # fmt: skip
    assert "rose on every seed" in text and "loss had not flattened" in text
    assert "The schedule bounds it: 1000 iterations cost 50 min a seed" in text and "64,500" in text
    flat = {**rising, "AP_by_iteration": [{"step": 500, "AP": [17.5, 18.0]}, {"step": 1000, "AP": [17.0, 18.5]}],
            "loss_flattened": [True, True]}  # fmt: skip
    text = zoo_results.what_bounds(flat, 85.0, schedule)
    assert "did not rise on every seed" in text and "would not close the gap alone" in text and "had flattened" in text
    assert "not measured" in zoo_results.what_bounds({**rising, "AP_by_iteration": None}, 85.0, {})


def test_the_untrained_unit_takes_the_depth_bins_from_the_training_labels(tiny_tree: Path, tiny_shards: Path,
                                                                          tmp_path: Path) -> None:  # fmt: skip
    # Classification's recipe asks for its depth-bin range "from the training labels", which zoo
    # train resolves: its untrained weights must be the model training starts from (the unit could not
    # build the model at all before)
    from model_zoo.checkpoint import load_checkpoint
    from model_zoo.train import latest_checkpoint

    out, docs = tmp_path / "run", tmp_path / "docs"
    done = launch(tiny_tree, tiny_shards, out, docs, "--seeds", "0", row="cls")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "cls untrained: AP" in done.stdout and "cls seed 0: AP" in done.stdout
    untrained = load_checkpoint(out / "runs" / "cpu_dgcan_cls" / "untrained.pt").config["model"]
    trained = load_checkpoint(latest_checkpoint(out / "runs" / "cpu_dgcan_cls" / "seed0")).config["model"]
    assert len(untrained["depth_bin_range"]) == 2 and untrained["depth_bin_range"] == trained["depth_bin_range"]
    units = docs / "results" / "units" / "cls"
    untrained_hash = json.loads((units / "untrained.json").read_text())["recipe_hash"]
    assert untrained_hash == json.loads((units / "seed0.json").read_text())["recipe_hash"]  # the recipe's, unresolved


#: A benchmark small enough to synthesize in a test (about 10 s): one object, two scenes of one view.
TINY_BENCHMARK = ("Benchmark(name='tiny', synth=('--scenes', '0,1', '--views', '1', '--objects-per-scene', '1', "
                  "'--num-objects', '1', '--label-density', 'tiny', '--camera', 'realsense', '--seed', '7'), "
                  "train_scenes='0', test_scenes='1')")  # fmt: skip


def script_snippet(code: str) -> list[str]:
    """A Python command running ``code`` with benchmarks/zoo_results.py imported as ``z``."""
    head = f"import sys; sys.path.insert(0, {str(SCRIPT.parent)!r}); import zoo_results as z"
    return [sys.executable, "-c", f"{head}; from zoo_results import Benchmark; from pathlib import Path; {code}"]


def test_parts_started_side_by_side_make_the_data_once(tmp_path: Path) -> None:
    # two parts started at once on a fresh machine both synthesized into the same tree (the second
    # rewriting files the first had built shards from): the second must wait for the first's data
    out = tmp_path / "run"
    cmd = script_snippet(f"print(z.make_data({TINY_BENCHMARK}, Path({str(out)!r}), 1)[2])")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    parts = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
             for _ in range(2)]  # fmt: skip
    logs = [p.communicate(timeout=300)[0] for p in parts]
    assert [p.returncode for p in parts] == [0, 0], logs
    both = "".join(logs)
    assert both.count("$ graspnet-planar synth") == 1 and both.count("$ graspnet-planar build") == 1, both
    assert (out / "shards" / "manifest.json").is_file() and (out / "graspnet" / ".synth-done").is_file()
    assert json.loads((out / "data.json").read_text())["commands"][0].startswith("graspnet-planar synth")


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


def test_a_stopped_run_stops_its_stage_and_the_stage_workers(tmp_path: Path) -> None:
    # `pkill -f zoo_results` once left its synth running on its own, rewriting the tree for minutes
    import signal
    import time

    # a stage with a pool worker of its own, as synth and build have with -j
    stage = ("import os, time\n"
             "from graspnet_planar.executors import make_executor\n"
             "with make_executor('local', jobs=1) as pool:\n"
             "    print(os.getpid(), pool.submit(os.getpid).result(), flush=True)\n"
             "    pool.submit(time.sleep, 120); time.sleep(120)\n")  # fmt: skip
    cmd = script_snippet(f"z.exit_on_sigterm(); import subprocess; subprocess.run([sys.executable, '-c', {stage!r}])")
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as run_:
        assert run_.stdout is not None and run_.stderr is not None
        pids = [int(p) for p in run_.stdout.readline().split()]
        assert len(pids) == 2 and all(alive(p) for p in pids), run_.stderr.read()
        run_.send_signal(signal.SIGTERM)
        assert run_.wait(timeout=30) == 128 + signal.SIGTERM
    deadline = time.monotonic() + 10
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in pids), f"still running after the run stopped: {[p for p in pids if alive(p)]}"
