from __future__ import annotations

import pytest

from graspnet_planar import ConfigError
from graspnet_planar.config import PipelineConfig, config_hash, load_config


def test_defaults_and_hash_stability():
    cfg = load_config()
    assert cfg == PipelineConfig()
    assert cfg.views.max_tilt_deg == 15.0
    assert config_hash(cfg) == config_hash(load_config())
    assert config_hash(cfg) != config_hash(load_config(overrides=["grasps.max_approach_deg=20"]))
    assert len(config_hash(cfg)) == 16


def test_toml_then_overrides(tmp_path):
    path = tmp_path / "build.toml"
    path.write_text("[grasps]\nmax_approach_deg = 25\n[refine]\nenabled = true\n")
    overrides = ["grasps.max_approach_deg=12.5", "rescore.model=\"exact\"", "rescore.friction_coefficients=[0.4, 0.8]"]
    cfg = load_config(path, overrides)
    assert cfg.grasps.max_approach_deg == 12.5
    assert cfg.refine.enabled is True
    assert cfg.rescore.friction_coefficients == (0.4, 0.8)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["grasp.max_approach_deg=20"], "did you mean 'grasps.max_approach_deg'"),
        (["refine.enable=true"], "did you mean 'refine.enabled'"),
        (["refine.enabled=3"], "expected true or false"),
        (["views.max_tilt_deg=abc"], "expected a number"),
        (["views.max_tilt_deg=120"], "must be in"),
        (["novalue"], "expected key=value"),
    ],
)
def test_bad_overrides(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=overrides)


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[views\n")
    with pytest.raises(ConfigError, match="bad.toml: invalid TOML"):
        load_config(bad)
    typo = tmp_path / "typo.toml"
    typo.write_text("[view]\nmax_tilt_deg = 10\n")
    with pytest.raises(ConfigError, match=r"typo.toml: unknown config key 'view.max_tilt_deg'; did you mean"):
        load_config(typo)
