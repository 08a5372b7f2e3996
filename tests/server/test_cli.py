"""The host's commands: ``graspnet-planar server ...`` and ``worker`` through the real CLI, and the
serve command's start-up migration rule."""

from __future__ import annotations

import re

import pytest
from click.testing import CliRunner

from benchmark.server import db, services
from benchmark.server.cli import _auto_migrate
from benchmark.server.config import ServerConfig
from benchmark.server.storage import ArtefactStore
from graspnet_planar.cli import main

from .conftest import pg_database, phase

TOKEN = re.compile(r"^gpp_[A-Za-z0-9_-]{43}$", re.M)


def run(*args: str, code: int = 0) -> str:
    result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == code, result.output
    return result.output


def token_of(output: str) -> str:
    found = TOKEN.findall(output)
    assert len(found) == 1, output
    return found[0]


@pytest.mark.slow
def test_host_commands(server_config, make_submission):
    cfg_path = server_config(phases=[phase("open", max_per_day=2), phase("blind", visibility="blind")])
    cfg = ["--config", cfg_path]
    config = ServerConfig.load(cfg_path)
    assert "run `graspnet-planar server migrate --config" in run("server", "teams", *cfg, code=2)
    assert "at revision 0001 (was empty)" in run("server", "migrate", *cfg)
    assert "already at revision 0001" in run("server", "migrate", *cfg)

    boss = token_of(run("server", "create-admin", "boss", *cfg))
    alpha = token_of(run("server", "create-team", "alpha", *cfg))
    assert "exists" in run("server", "create-team", "alpha", *cfg, code=2)
    assert "not allowed" in run("server", "create-team", "bad/name", *cfg, code=2)
    alpha2 = token_of(run("server", "token", "alpha", *cfg))
    assert "no team named 'nobody'" in run("server", "token", "nobody", *cfg, code=2)
    engine = db.make_engine(config.database)
    sessions = db.session_factory(engine)
    try:
        with sessions() as s:
            assert services.authenticate(s, boss).privileged and services.authenticate(s, alpha2).name == "alpha"
        assert "revoked 1 token" in run("server", "token", "alpha", "--revoke", "--prefix", alpha[:12], *cfg)
        with sessions() as s, pytest.raises(services.Unauthorized):
            services.authenticate(s, alpha)
        teams = run("server", "teams", *cfg)
        assert re.search(r"^alpha\s+1\s+0", teams, re.M) and re.search(r"^boss\s+admin\s+1\s+0", teams, re.M)

        # baselines: validated (problems printed, nothing queued), then queued under a host team
        broken = run("server", "add-baseline", make_submission(drop_views=1), "--phase", "open", "--method", "ref",
                     *cfg, code=2)  # fmt: skip
        assert "missing: every expected view needs a file" in broken and "error: the submission has 1 problem" in broken
        out = run("server", "add-baseline", make_submission(n=4), "--phase", "open", "--method", "reference", *cfg)
        baseline = re.search(r"queued as submission ([0-9a-f]{32})", out)[1]
        assert "queued: 1" in run("server", "status", *cfg)
        listing = run("server", "submissions", *cfg)
        assert baseline in listing and "baselines" in listing and "queued" in listing

        assert "1 jobs handled" in run("worker", *cfg, "--until-empty", "--id", "cli-worker", "--poll", "0.1")
        status = run("server", "status", *cfg)
        assert "queued: 0" in status and "cli-worker" in status and "1 done" in status
        with sessions() as s:
            board = services.leaderboard(s, config, "open", "realsense")
            assert [(r["team"], r["method"], r["baseline"], r["rank"]) for r in board["rows"]] == [
                ("baselines", "reference", True, None)]  # fmt: skip

        assert "give --submission ID" in run("server", "rerun", *cfg, code=2)
        out = run("server", "rerun", "--all", "--evaluator-version", "v2", *cfg)
        assert "queued 1 re-run job at evaluator version v2 (the config says" in out
        assert "warning: 1 queued at evaluator version v2" in run("server", "status", *cfg)
        assert f"submission {baseline} cancelled" in run("server", "cancel", baseline, *cfg)
        assert "only queued or running" in run("server", "cancel", baseline, *cfg, code=2)
        assert "no such submission" in run("server", "cancel", "f" * 32, *cfg, code=2)

        assert "phase 'blind' revealed" in run("server", "reveal", "blind", *cfg)
        assert "no phase 'nope'" in run("server", "reveal", "nope", *cfg, code=2)
        with sessions() as s:
            assert services.phase_view(s, config, "blind")["revealed"]
        assert "frozen" in run("server", "freeze", "open", *cfg)
        with sessions() as s, pytest.raises(services.PhaseClosed):
            services.accept_submission(s, config, ArtefactStore(config.artefacts),
                                       services.get_team(s, "alpha"), "open", make_submission())  # fmt: skip
        assert "accepts submissions again" in run("server", "freeze", "open", "--unfreeze", *cfg)
    finally:
        engine.dispose()


def test_serve_migrates_only_an_empty_sqlite_database(server_config, pg_url):
    config = ServerConfig.load(server_config())
    assert db.current_revision(config.database) is None
    _auto_migrate(config)
    assert db.current_revision(config.database) == db.head_revision()
    assert config.artefacts.is_dir()
    with pg_database(pg_url) as url:
        pg_config = config.with_changes(database=url)
        with pytest.raises(db.SchemaError, match="server migrate"):
            _auto_migrate(pg_config)
        assert db.current_revision(url) is None  # PostgreSQL is never migrated behind the host's back


def test_config_errors_are_one_line(tmp_path):
    bad = tmp_path / "b.toml"
    bad.write_text("schema = 1\n[benchmark]\nname = 'x'\nground_truth = 'gt'\n[[phase]]\nname = 'p'\n")
    out = run("server", "status", "--config", bad, code=2)
    assert out.startswith("error: ") and "phase 'p'.start: required" in out


@pytest.mark.slow
def test_inline_workers_end_with_the_server(server_config):
    import os
    import signal
    import time

    from benchmark.server.db import Worker

    from .conftest import start_live_server

    cfg_path = server_config()
    server = start_live_server(cfg_path, workers_inline=1)
    config = ServerConfig.load(cfg_path)
    engine = db.make_engine(config.database)
    sessions = db.session_factory(engine)

    def workers() -> list:
        with sessions() as s:
            return list(s.query(Worker))

    def wait(predicate, what: str) -> None:
        deadline = time.monotonic() + 120  # guards against a hang only
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what}\n{server.log()[-3000:]}"
            time.sleep(0.1)

    try:
        wait(lambda: any(w.stopped_at is None for w in workers()), "the inline worker to register")
        os.kill(server.process.pid, signal.SIGKILL)  # the server dies without any clean-up of its own
        server.process.wait(30)
        wait(lambda: all(w.stopped_at is not None for w in workers()), "the inline worker to stop")
        assert "its parent process" in server.log()
    finally:
        server.stop()
        engine.dispose()
