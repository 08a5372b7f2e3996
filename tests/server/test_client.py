"""``graspnet-planar submit`` against a live server (uvicorn in a subprocess, one inline worker)."""

from __future__ import annotations

import datetime as dt
import zipfile

import pytest
from click.testing import CliRunner

from graspnet_planar.cli import main

from .conftest import free_port, new_team, phase, start_live_server, write_config


@pytest.fixture(scope="module")
def server(tiny_tree, tmp_path_factory):
    config = write_config(
        tmp_path_factory.mktemp("client_server"),
        tiny_tree,
        phases=[phase("open", max_per_day=3), phase("closed", end=dt.datetime(2021, 1, 1, tzinfo=dt.UTC))],
    )
    live = start_live_server(config, workers_inline=1)
    yield live
    live.stop()


def submit(server, *args: str, token: str | None = None, env: dict[str, str] | None = None):
    argv = ["submit", *args, "--server", server.url, "--poll", "0.5", "--timeout", "300"]
    if token:
        argv += ["--token", token]
    return CliRunner().invoke(main, argv, env=env)


@pytest.mark.slow
def test_submit_and_wait_for_the_scores(server, make_submission):
    from benchmark.server.client import BenchmarkClient

    token = new_team(server.config_path, "cli-team")
    folder = make_submission(labels=True, n=300, as_zip=False)  # a folder: zipped by the client
    result = submit(
        server,
        str(folder),
        "--phase",
        "open",
        "--method",
        "cli net",
        "--code-url",
        "https://example.org/code",
        "--wait",
        env={"GRASPNET_PLANAR_TOKEN": token},
    )
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0].startswith("accepted: submission ") and "queue position" in lines[0]
    public_id = lines[0].split()[2]
    assert lines[1] == f"status: {server.url}/submissions/{public_id}"
    scores = {line.split()[0]: float(line.split()[1]) for line in lines[3:]}
    assert lines[2].split() == ["metric", "value"] and set(scores) >= {"all/AP", "all/AP0.8", "all/AP0.4"}
    assert scores["all/AP"] > 10
    with BenchmarkClient(server.url) as anonymous:
        board = anonymous._request("GET", "/api/v1/phases/open/leaderboard", params={"camera": "realsense"})
    row = next(r for r in board["rows"] if r["team"] == "cli-team")
    assert row["method"] == "cli net" and row["scores"]["all/AP"] == pytest.approx(scores["all/AP"], abs=1e-3)


def test_refusals_and_exit_codes(server, make_submission, tmp_path):
    from benchmark.server.client import BenchmarkClient

    token = new_team(server.config_path, "cli-refused")
    good = make_submission()

    local = submit(server, str(make_submission(bad_rows=2)), "--phase", "open", token=token)
    assert local.exit_code == 1 and "refused locally: 2 problems" in local.output
    assert "row 0: non-finite" in local.stdout and "row 1: non-finite" in local.stdout
    with BenchmarkClient(server.url, token) as client:
        assert client.me()["quotas"]["open"]["used_today"] == 0  # nothing was uploaded

    remote = submit(server, str(make_submission(drop_views=1)), "--phase", "open", "--no-check", token=token)
    assert remote.exit_code == 1 and "refused (422)" in remote.output
    assert "scene_0000/realsense/0000.npy: missing" in remote.stdout

    closed = submit(server, str(good), "--phase", "closed", token=token)
    assert closed.exit_code == 1 and "refused (409)" in closed.output

    for _ in range(3):
        assert submit(server, str(good), "--phase", "open", token=token).exit_code == 0
    quota = submit(server, str(good), "--phase", "open", token=token)
    assert quota.exit_code == 1 and "refused (429)" in quota.output
    assert "quota: 3 of 3 used today" in quota.output and "try again in" in quota.output

    assert submit(server, str(good), "--phase", "open", token="gpp_" + "x" * 43).exit_code == 2
    unknown = submit(server, str(good), "--phase", "nope", token=token)
    assert unknown.exit_code == 2 and "unknown phase 'nope'" in unknown.output
    gone = CliRunner().invoke(
        main, ["submit", str(good), "--server", f"http://127.0.0.1:{free_port()}", "--token", token, "--phase", "open"]
    )
    assert gone.exit_code == 2 and "error:" in gone.output
    usage = CliRunner().invoke(
        main, ["submit", str(good), "--server", server.url, "--phase", "open"], env={"GRASPNET_PLANAR_TOKEN": ""}
    )
    assert usage.exit_code == 2 and "--token" in usage.output

    huge = tmp_path / "huge.zip"
    with zipfile.ZipFile(huge, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr("noise.bin", bytes(9 * 2**20))
    big = submit(server, str(huge), "--phase", "open", "--no-check", token=token)
    assert big.exit_code == 1 and "over the server's 8 MiB upload limit" in big.output


def test_folder_zip_is_deterministic(make_submission, tmp_path):
    from benchmark.server.storage import zip_folder

    folder = make_submission(as_zip=False)
    a, b = zip_folder(folder, tmp_path / "a.zip"), zip_folder(folder, tmp_path / "b.zip")
    assert a.read_bytes() == b.read_bytes()
    assert zipfile.ZipFile(a).namelist()[0] == "scene_0000/realsense/0000.npy"
