"""Recipes: TOML + ``--set``, did-you-mean, builder-checked model options, ``extends``, hashes, packaged configs."""

from __future__ import annotations

from pathlib import Path

import pytest

from graspnet_planar.errors import ConfigError
from model_zoo.config import (
    CONFIG_DIR,
    config_from_dict,
    load_zoo_config,
    packaged_configs,
    recipe_hash,
    resolve_config_path,
)
from model_zoo.registry import MODELS, build_model, builder_options

from .tiny_model import tiny

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def tiny_registered(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(MODELS, "tiny", tiny)


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_defaults_are_the_papers_schedule() -> None:
    cfg = load_zoo_config(check_model=False)
    t = cfg.train
    assert (t.lr, t.momentum, t.weight_decay, t.batch_size) == (5e-4, 0.9, 1e-4, 4)
    assert t.lr_steps == (43000,) and t.warmup_iters == 500 and t.grad_clip == 35.0 and t.amp


def test_file_and_overrides(tmp_path: Path, tiny_registered: None) -> None:
    path = write(
        tmp_path / "r.toml",
        'description = "a test"\n[model]\nname = "tiny"\nchannels = 4\n[train]\nlr = 1\nlr_steps = [10, 20]\n',
    )
    cfg = load_zoo_config(path, ["train.max_iters=7", "model.stride=4", "data.cameras=['kinect']"])
    assert cfg.name == "r" and cfg.description == "a test"
    assert cfg.model.name == "tiny" and dict(cfg.model.options) == {"channels": 4, "stride": 4}
    assert cfg.train.lr == 1.0 and isinstance(cfg.train.lr, float)  # int → float
    assert cfg.train.lr_steps == (10, 20) and cfg.train.max_iters == 7
    assert cfg.data.cameras == ("kinect",)
    model = build_model(cfg)
    assert model.name == "tiny" and model.stride == 4


def test_bare_word_override_is_a_string(tiny_registered: None) -> None:
    assert load_zoo_config(None, ["train.device=cpu"], check_model=False).train.device == "cpu"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("train.lrr=0.1", "did you mean 'train.lr'"),
        ("trian.lr=0.1", "did you mean 'train.lr'"),
        ("model.chanels=3", "did you mean 'model.channels'"),
        ("train.max_iters='many'", "expected an integer"),
        ("train.amp=1", "expected true or false"),
        ("model.channels=2.5", "model.channels: expected an integer"),
        ("train.lr=-1", "train.lr must be > 0"),
        ("train.lr_steps=[20, 10]", "lr_steps must be increasing"),
        ("data.cameras=['webcam']", "data.cameras"),
        ("data.train_scenes='9-3'", "not a valid range"),
        ("model.name='dgcn'", "did you mean 'dgcan'"),
        ("extends='dgcan_r50'", "unknown config key 'extends'"),
        ("train.lr", "expected key=value"),
    ],
)
def test_bad_keys_and_values(tiny_registered: None, override: str, message: str) -> None:
    base = [] if override.startswith("model.name") else ["model.name=tiny"]
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("[", r"\[")):
        load_zoo_config(None, [*base, override])


def test_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_zoo_config(write(tmp_path / "bad.toml", "[train\nlr = 1"), check_model=False)
    with pytest.raises(ConfigError, match="no such config file or packaged recipe; did you mean dgcan_r50"):
        load_zoo_config("dgcan_r5O", check_model=False)


def test_builder_with_var_keywords_accepts_any_option(monkeypatch: pytest.MonkeyPatch) -> None:
    def loose(**kwargs):  # type: ignore[no-untyped-def]
        return tiny()

    monkeypatch.setitem(MODELS, "loose", loose)
    assert builder_options("loose") is None
    assert load_zoo_config(None, ["model.name=loose", "model.anything=3"]).model.options == {"anything": 3}


def test_extends_overrides_and_loops(tmp_path: Path, tiny_registered: None) -> None:
    base = '[model]\nname = "tiny"\nchannels = 4\nstride = 4\n[train]\nlr = 0.1\nmax_iters = 9\n'
    write(tmp_path / "base.toml", base)
    child = write(tmp_path / "child.toml", 'extends = "base.toml"\n[model]\nchannels = 6\n[train]\nlr = 0.2\n')
    cfg = load_zoo_config(child)
    assert cfg.name == "child"
    assert dict(cfg.model.options) == {"channels": 6, "stride": 4}
    assert (cfg.train.lr, cfg.train.max_iters) == (0.2, 9)
    # a child naming another model does not inherit the parent's model options
    other = write(tmp_path / "other.toml", 'extends = "base.toml"\n[model]\nname = "tiny"\n')
    assert dict(load_zoo_config(other).model.options) == {"channels": 4, "stride": 4}  # same model: inherited
    monkeypatch_model = write(tmp_path / "swap.toml", 'extends = "base.toml"\n[model]\nname = "ggcnn2"\n')
    assert load_zoo_config(monkeypatch_model, check_model=False).model.options == {}
    write(tmp_path / "a.toml", 'extends = "b.toml"\n')
    write(tmp_path / "b.toml", 'extends = "a.toml"\n')
    with pytest.raises(ConfigError, match="loops back"):
        load_zoo_config(tmp_path / "a.toml", check_model=False)
    write(tmp_path / "orphan.toml", 'extends = "nowhere"\n')
    with pytest.raises(ConfigError, match="orphan.toml: extends: nowhere"):
        load_zoo_config(tmp_path / "orphan.toml", check_model=False)


def test_hash_ignores_where_and_how_fast(tiny_registered: None) -> None:
    base = load_zoo_config(None, ["model.name=tiny"])
    same = load_zoo_config(
        None, ["model.name=tiny", "data.shards='/elsewhere'", "train.device=cpu", "data.num_workers=0", "name='x'"]
    )
    assert recipe_hash(base) == recipe_hash(same)
    for change in ("train.lr=0.001", "model.channels=3", "data.scale=0.5", "train.seed=1"):
        assert recipe_hash(load_zoo_config(None, ["model.name=tiny", change])) != recipe_hash(base), change
    assert len(recipe_hash(base)) == 16


def test_hash_includes_the_builders_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    """An option left to the builder's default is hashed as that default: the same hash as stating
    it, another hash once the default changes (a ``regression_pixels`` default changed without it)."""

    def tiny_a(*, channels: int = 8, regression_pixels: str = "labels") -> object:
        return tiny(channels=channels)

    def tiny_b(*, channels: int = 8, regression_pixels: str = "all") -> object:
        return tiny(channels=channels)

    monkeypatch.setitem(MODELS, "tiny", tiny_a)
    implicit = recipe_hash(load_zoo_config(None, ["model.name=tiny"]))
    assert implicit == recipe_hash(load_zoo_config(None, ["model.name=tiny", "model.regression_pixels=labels"]))
    monkeypatch.setitem(MODELS, "tiny", tiny_b)
    assert recipe_hash(load_zoo_config(None, ["model.name=tiny"])) != implicit
    assert recipe_hash(load_zoo_config(None, ["model.name=tiny", "model.regression_pixels=labels"])) == implicit


def test_toml_and_dict_round_trips(tmp_path: Path, tiny_registered: None) -> None:
    cfg = load_zoo_config(None, ["model.name=tiny", "model.channels=3", "train.lr_steps=[5, 8]", "data.scale=0.25"])
    again = load_zoo_config(write(tmp_path / f"{cfg.name}.toml", cfg.to_toml()))
    assert again == cfg
    assert config_from_dict(cfg.to_dict()) == cfg


def test_packaged_names_and_the_configs_link(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert (REPO / "configs").resolve() == CONFIG_DIR
    names = packaged_configs()
    for required in ("dgcan_r50", "dgcan_rgb", "dgcan_rgd", "dgcan_sum", "dgcan_concat", "dgcan_cls", "dgcan_center",
                     "ggcnn2", "grconvnet", "chu", "demo_tiny"):  # fmt: skip
        assert required in names, required
    monkeypatch.chdir(tmp_path)  # no ./configs here: names still resolve
    assert resolve_config_path("dgcan_r50") == names["dgcan_r50"]
    assert resolve_config_path("configs/dgcan_r50.toml") == names["dgcan_r50"]
    assert resolve_config_path("dgcan_r50.toml") == names["dgcan_r50"]
    write(tmp_path / "dgcan_r50.toml", "")  # a local file wins over the packaged one
    assert resolve_config_path("dgcan_r50.toml") == Path("dgcan_r50.toml")


# (ablation, the model options it changes relative to dgcan_r50)
ABLATIONS = {
    "dgcan_rgb": {"fusion": "rgb"},
    "dgcan_rgd": {"fusion": "rgd"},
    "dgcan_sum": {"fusion": "sum"},
    "dgcan_concat": {"fusion": "concat"},
    "dgcan_cls": {"depth_mode": "classification"},
    "dgcan_center": {"depth_mode": "center"},
}


@pytest.mark.parametrize(
    ("name", "base"), [(n, "dgcan_r50") for n in ABLATIONS] + [(f"cpu_{n}", "cpu_dgcan") for n in ABLATIONS]
)
def test_each_ablation_changes_exactly_one_thing(name: str, base: str) -> None:
    paper = load_zoo_config(base, check_model=False).to_dict()
    ablation = load_zoo_config(name, check_model=False).to_dict()
    changed = {
        f"{section}.{key}": ablation[section].get(key)
        for section in ("model", "data", "train", "predict")
        for key in set(paper[section]) | set(ablation[section])
        if paper[section].get(key) != ablation[section].get(key)
    }
    assert changed == {f"model.{k}": v for k, v in ABLATIONS[name.removeprefix("cpu_")].items()}


@pytest.mark.parametrize("name", sorted(packaged_configs()))
def test_every_packaged_recipe_checks_against_its_builder(name: str) -> None:
    cfg = load_zoo_config(name)  # imports the builder: every option must be one of its keyword arguments
    assert cfg.description, f"{name}: a packaged recipe says what it is"


def test_the_paper_recipe() -> None:
    cfg = load_zoo_config("dgcan_r50")
    t, m = cfg.train, cfg.model.options
    assert (t.optimizer, t.lr, t.momentum, t.weight_decay, t.batch_size, t.lr_steps) == ("sgd", 5e-4, 0.9, 1e-4, 4,
                                                                                        (43000,))  # fmt: skip
    assert (m["backbone"], m["fusion"], m["depth_mode"]) == ("resnet50", "lca", "regression")
    assert cfg.data.scale == 1.0 and cfg.data.flip_prob == 0.5 and not cfg.predict.collision_filter
    assert load_zoo_config("dgcan_r50_cd").predict.collision_filter
