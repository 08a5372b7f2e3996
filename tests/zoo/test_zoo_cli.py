"""``graspnet-planar zoo list / config / train / predict``, through the main CLI and its plugin entry point."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from graspnet_planar.cli import main
from model_zoo.registry import MODELS

from .tiny_model import tiny


@pytest.fixture
def runner(monkeypatch: pytest.MonkeyPatch) -> CliRunner:
    monkeypatch.setitem(MODELS, "tiny", tiny)
    return CliRunner()


def test_list_shows_models_and_recipes(runner: CliRunner) -> None:
    result = runner.invoke(main, ["zoo", "list"])
    assert result.exit_code == 0, result.output
    for name in ("dgcan", "chu", "ggcnn2", "grconvnet", "tiny"):
        assert f"  {name} " in result.output
    assert "[available]" in result.output
    for recipe in ("dgcan_r50", "dgcan_rgb", "dgcan_center", "cpu_dgcan", "demo_tiny"):
        assert f"  {recipe} " in result.output


def test_config_prints_the_resolved_recipe(runner: CliRunner, tmp_path: Path) -> None:
    result = runner.invoke(main, ["zoo", "config", "--config", "configs/dgcan_rgb.toml", "--set", "train.lr=0.01"])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("# recipe dgcan_rgb, hash ")
    assert 'fusion = "rgb"' in result.output and "lr = 0.01" in result.output
    (tmp_path / "resolved.toml").write_text(result.output)
    again = runner.invoke(main, ["zoo", "config", "--config", str(tmp_path / "resolved.toml")])
    assert again.output.splitlines()[1:] == result.output.splitlines()[1:]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--config", "dgcan_r50", "--set", "train.lerning_rate=1"], "unknown config key 'train.lerning_rate'"),
        (["--config", "dgcan_r50", "--set", "model.fuson=sum"], "did you mean 'model.fusion'"),
        (["--config", "dgcan_r5"], "no such config file or packaged recipe; did you mean dgcan_r50"),
    ],
)
def test_bad_recipes_are_one_line_errors(runner: CliRunner, args: list[str], message: str) -> None:
    result = runner.invoke(main, ["zoo", "config", *args])
    assert result.exit_code == 2
    assert message in result.output and "Traceback" not in result.output


def test_train_predict_validate_score(runner: CliRunner, tiny_shards: Path, tiny_tree: Path, tmp_path: Path) -> None:
    recipe = tmp_path / "tiny_cli.toml"
    recipe.write_text(
        'description = "cli test"\n[model]\nname = "tiny"\nthreshold = 0.0\n'
        '[data]\nscale = 0.125\nnum_workers = 0\ntrain_scenes = "0-1"\n'
        "[train]\nmax_iters = 3\nbatch_size = 2\nwarmup_iters = 0\nlr_steps = []\nlr = 0.05\ncheckpoint_every = 2\n"
    )
    run = tmp_path / "run"
    args = ["zoo", "train", "--config", str(recipe), "--shards", str(tiny_shards), "--out", str(run), "--quiet",
            "--device", "cpu"]  # fmt: skip
    result = runner.invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "3 iterations" in result.output and (run / "model.pt").is_file()
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 1  # log_every 20: the last step only
    again = runner.invoke(main, args)  # the run exists: refused, nothing overwritten
    assert again.exit_code == 2 and "pass --resume" in again.output
    resumed = runner.invoke(main, [*args, "--resume", "--set", "train.max_iters=4"])
    assert resumed.exit_code == 0, resumed.output
    assert "4 iterations" in resumed.output

    pred = tmp_path / "pred"
    result = runner.invoke(main, ["zoo", "predict", "--weights", str(run), "--shards", str(tiny_shards), "--out",
                                  str(pred), "--camera", "realsense", "--scenes", "0", "--quiet"])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "validated OK" in result.output
    meta = json.loads((pred / "submission.json").read_text())
    assert meta["format"] == "planar-v1" and meta["method"] == "tiny_cli"

    where = ["--root", str(tiny_tree), "--camera", "realsense", "--split", "custom", "--scenes", "0"]
    checked = runner.invoke(main, ["bench", "validate", str(pred), *where, "--protocol", "graspnet-planar-v1"])
    assert checked.exit_code == 0, checked.output
    scored = runner.invoke(main, ["bench", "score", *where, "--pred", str(pred), "--json", str(tmp_path / "r.json")])
    assert scored.exit_code == 0, scored.output
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["protocol"]["name"] == "graspnet-planar-v1" and 0 <= report["results"]["AP"] <= 1

    refused = runner.invoke(main, ["zoo", "predict", "--weights", str(run), "--shards", str(tiny_shards), "--out",
                                   str(pred), "--camera", "realsense", "--quiet"])  # fmt: skip
    assert refused.exit_code == 2 and "exists" in refused.output
