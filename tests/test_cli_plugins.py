"""The plugin seam of the ``graspnet-planar`` command line."""

from __future__ import annotations

from importlib.metadata import EntryPoint

from click.testing import CliRunner

from graspnet_planar import cli


def test_a_plugin_whose_extra_is_missing_says_what_to_install(monkeypatch) -> None:
    missing = EntryPoint(name="zoo", value="model_zoo.no_such_module:zoo", group=cli.PLUGIN_GROUP)
    monkeypatch.setattr(cli, "_plugins", lambda: {"zoo": missing})
    runner = CliRunner()
    listing = runner.invoke(cli.main, ["--help"])
    assert listing.exit_code == 0 and "zoo" in listing.output
    result = runner.invoke(cli.main, ["zoo", "train", "--config", "x.toml"])
    assert result.exit_code == 2
    assert "pip install 'graspnet-planar[zoo]'" in result.output
    assert "model_zoo.no_such_module" in result.output


def test_installed_plugins_are_listed() -> None:
    names = set(cli._plugins())
    assert {"bench", "serve", "worker", "server", "submit", "zoo"} <= names
