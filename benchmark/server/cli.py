"""The server's commands of ``graspnet-planar``: ``serve``, ``worker`` and the host's ``server ...`` group.

Wired into the main CLI through the ``graspnet_planar.commands`` entry points. Library code logs;
only this module prints. Every command takes ``--config benchmark.toml`` (or
``$GRASPNET_PLANAR_SERVER_CONFIG``). Host guide: ``docs/server.md``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import click

from benchmark.server.config import ServerConfig

__all__ = ["serve", "server", "worker"]

log = logging.getLogger(__name__)

_CONFIG_ENV = "GRASPNET_PLANAR_SERVER_CONFIG"


def _config_option(fn: Callable[..., Any]) -> Callable[..., Any]:
    return click.option(
        "--config", "config_path", required=True, envvar=_CONFIG_ENV, show_envvar=True,
        type=click.Path(exists=True, dir_okay=False, path_type=Path), help="The benchmark TOML file.",
    )(fn)  # fmt: skip


def _load(config_path: Path) -> ServerConfig:
    return ServerConfig.load(config_path)


def _prepare_folders(config: ServerConfig) -> None:
    """The SQLite file's folder and the artefact folder exist."""
    if config.is_sqlite and ":///" in config.database:
        path = config.database.split(":///", 1)[1]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
    config.artefacts.mkdir(parents=True, exist_ok=True)


@contextlib.contextmanager
def _session(config: ServerConfig, *, check: bool = True) -> Iterator[Any]:
    from benchmark.server import db

    engine = db.make_engine(config.database)
    try:
        if check:
            db.check_schema(engine, config_path=config.path)
        with db.session_factory(engine)() as session:
            yield session
    finally:
        engine.dispose()


def _host_viewer() -> Any:
    """A privileged stand-in for the host at the console (never stored)."""
    from benchmark.server.db import Team

    return Team(name="host (console)", is_admin=True, is_host=True)


def _print_token(team: str, token: str) -> None:
    click.echo(f"token for team {team!r} (shown once: store it now; only its hash is kept):")
    click.echo(token)


# ----------------------------------------------------------------------------- serve / worker
def _auto_migrate(config: ServerConfig) -> None:
    """An empty SQLite database is migrated on start; any other database must already be at head."""
    from benchmark.server import db

    _prepare_folders(config)
    engine = db.make_engine(config.database)
    try:
        if config.is_sqlite and db.is_empty(engine):
            log.info("empty SQLite database %s: creating the schema", config.database)
            db.upgrade(engine)
        db.check_schema(engine, config_path=config.path)
    finally:
        engine.dispose()


@click.command("serve")
@_config_option
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to listen on.")
@click.option("--port", default=8000, show_default=True, type=click.IntRange(1, 65535))
@click.option("--workers-inline", default=0, show_default=True, type=click.IntRange(0, 64),
              help="Also start this many scoring workers as child processes (a one-command demo).")  # fmt: skip
def serve(config_path: Path, host: str, port: int, workers_inline: int) -> None:
    """Run the benchmark web server (and optionally scoring workers).

    An empty SQLite database gets its schema here; PostgreSQL (and an SQLite database at an older
    revision) needs `graspnet-planar server migrate --config ...` first. Inline workers stop (and
    release their jobs) when the server exits, however it exits.
    """
    import uvicorn

    from benchmark.server.app import create_app

    config = _load(config_path)
    _auto_migrate(config)
    children = []
    try:
        for i in range(workers_inline):
            args = [sys.executable, "-m", "graspnet_planar", "worker", "--config", str(config_path),
                    "--id", f"inline-{port}-{i}", "--stop-with-parent", str(os.getpid())]  # fmt: skip
            children.append(subprocess.Popen(args))
        click.echo(f"{config.title}: http://{host}:{port}/ ({workers_inline} inline workers)", err=True)
        uvicorn.run(create_app(config), host=host, port=port, log_level="info")
    finally:
        for child in children:
            child.terminate()
        for child in children:
            try:
                child.wait(30)
            except subprocess.TimeoutExpired:
                child.kill()


@click.command("worker")
@_config_option
@click.option("--id", "worker_id", default=None, help="Worker name on the status page (default host-pid-random).")
@click.option("--once", is_flag=True, help="Handle at most one job, then exit.")
@click.option("--until-empty", is_flag=True, help="Exit when no job is left to claim.")
@click.option("--jobs", default=1, show_default=True, type=click.IntRange(1, 256),
              help="Scenes scored in parallel within a job.")  # fmt: skip
@click.option("--poll", "poll_s", default=2.0, show_default=True, type=click.FloatRange(0.05, 3600),
              help="Seconds between looks at an empty queue.")  # fmt: skip
@click.option("--stop-with-parent", type=int, default=None, hidden=True,
              help="Stop when the process with this pid (our parent: serve --workers-inline) is gone.")  # fmt: skip
def worker(config_path: Path, worker_id: str | None, once: bool, until_empty: bool, jobs: int, poll_s: float,
           stop_with_parent: int | None) -> None:  # fmt: skip
    """Score queued submissions (run one or more per machine; stop with SIGTERM)."""
    from benchmark.server.worker import run_worker

    logging.getLogger("benchmark.server").setLevel(min(logging.getLogger().level, logging.INFO))
    n = run_worker(_load(config_path), worker_id=worker_id, once=once, poll_s=poll_s, jobs=jobs,
                   until_empty=until_empty, parent_pid=stop_with_parent)  # fmt: skip
    click.echo(f"worker stopped: {n} jobs handled", err=True)


# ----------------------------------------------------------------------------- server (host admin)
server = click.Group("server", help="Host administration of a benchmark server (docs/server.md).")


@server.command("migrate")
@_config_option
def migrate(config_path: Path) -> None:
    """Create or upgrade the database schema to this code's revision."""
    from benchmark.server import db

    config = _load(config_path)
    _prepare_folders(config)
    before = db.current_revision(config.database)
    db.upgrade(config.database)
    after = db.current_revision(config.database)
    click.echo(f"database {'already ' if before == after else ''}at revision {after}"
               + ("" if before == after else f" (was {before or 'empty'})"))  # fmt: skip


def _create(config_path: Path, name: str, *, is_admin: bool, is_host: bool) -> None:
    from benchmark.server import services

    with _session(_load(config_path)) as session:
        team = services.create_team(session, name, is_admin=is_admin, is_host=is_host)
        token = services.issue_token(session, team)
    kind = "admin team" if is_admin else "host team" if is_host else "team"
    click.echo(f"created {kind} {name!r}")
    _print_token(name, token)


@server.command("create-admin")
@click.argument("name")
@_config_option
def create_admin(name: str, config_path: Path) -> None:
    """Create the host's admin team NAME and print its first token."""
    _create(config_path, name, is_admin=True, is_host=True)


@server.command("create-team")
@click.argument("name")
@_config_option
@click.option("--host", "is_host", is_flag=True, help="A host team (sees everything, not ranked).")
def create_team(name: str, config_path: Path, is_host: bool) -> None:
    """Create a participating team NAME and print its first token."""
    _create(config_path, name, is_admin=False, is_host=is_host)


@server.command("token")
@click.argument("team")
@_config_option
@click.option("--revoke", "revoke", is_flag=True, help="Revoke the team's tokens instead (all, or --prefix).")
@click.option("--prefix", default=None, help="With --revoke: only the token starting with this (gpp_XXXXXXXX).")
def token(team: str, config_path: Path, revoke: bool, prefix: str | None) -> None:
    """Issue a new API token for TEAM (or revoke its tokens)."""
    from benchmark.server import services

    with _session(_load(config_path)) as session:
        found = services.get_team(session, team)
        if revoke:
            n = services.revoke_tokens(session, found, prefix)
            click.echo(f"revoked {n} token{'s' * (n != 1)} of team {team!r}")
            return
        _print_token(team, services.issue_token(session, found))


@server.command("teams")
@_config_option
def teams(config_path: Path) -> None:
    """List the teams with their roles, active tokens and submissions."""
    from sqlalchemy import func, select

    from benchmark.server import services
    from benchmark.server.db import Submission, Token

    with _session(_load(config_path)) as session:
        rows = services.list_teams(session)
        tokens = dict(session.execute(select(Token.team_id, func.count(Token.id)).where(Token.revoked_at.is_(None))
                                      .group_by(Token.team_id)).all())  # fmt: skip
        subs = dict(session.execute(select(Submission.team_id, func.count(Submission.id))
                                    .group_by(Submission.team_id)).all())  # fmt: skip
    click.echo(f"{'team':<32} {'role':<6} {'tokens':>6} {'submissions':>11}  created")
    for t in rows:
        role = "admin" if t.is_admin else "host" if t.is_host else ""
        click.echo(f"{t.name:<32} {role:<6} {tokens.get(t.id, 0):>6} {subs.get(t.id, 0):>11}  "
                   f"{t.created_at:%Y-%m-%d %H:%M}")  # fmt: skip


@server.command("submissions")
@_config_option
@click.option("--phase", default=None, help="Only this phase.")
def submissions(config_path: Path, phase: str | None) -> None:
    """List every submission (newest first) with its team, status and error."""
    from benchmark.server import services

    with _session(_load(config_path)) as session:
        rows = services.submissions_for_host(session, phase=phase)
    for sub, team_name in rows:
        error = f"  {sub.public_error}" if sub.public_error else ""
        click.echo(f"{sub.public_id}  {sub.phase:<12} {sub.camera:<9} {sub.status:<9} {team_name:<24} "
                   f"{sub.created_at:%Y-%m-%d %H:%M:%S}  {sub.method or ''}{error}")  # fmt: skip


@server.command("rerun")
@_config_option
@click.option("--submission", "submission_ids", multiple=True, help="A submission id (repeatable).")
@click.option("--all", "all_", is_flag=True, help="Every submission (of --phase, if given).")
@click.option("--phase", default=None, help="Only submissions of this phase.")
@click.option("--evaluator-version", default=None,
              help="Version to score at (default: the config's, which the workers must run).")  # fmt: skip
def rerun(config_path: Path, submission_ids: tuple[str, ...], all_: bool, phase: str | None,
          evaluator_version: str | None) -> None:  # fmt: skip
    """Queue re-scoring jobs (after a scorer fix); earlier results stay as history."""
    from benchmark.server import services

    if bool(submission_ids) == all_:
        raise click.UsageError("give --submission ID (repeatable) or --all")
    config = _load(config_path)
    with _session(config) as session:
        n = services.rerun(session, config, evaluator_version=evaluator_version,
                           submission_ids=list(submission_ids) or None, phase=phase)  # fmt: skip
    version = evaluator_version or config.evaluator_version
    click.echo(f"queued {n} re-run job{'s' * (n != 1)} at evaluator version {version}"
               + ("" if version == config.evaluator_version else
                  f" (the config says {config.evaluator_version}: workers must run {version})"))  # fmt: skip


@server.command("reveal")
@click.argument("phase")
@_config_option
def reveal(phase: str, config_path: Path) -> None:
    """Reveal a blind phase's scores to everyone."""
    from benchmark.server import services

    config = _load(config_path)
    with _session(config) as session:
        services.reveal_phase(session, config, phase)
    click.echo(f"phase {phase!r} revealed")


@server.command("freeze")
@click.argument("phase")
@_config_option
@click.option("--unfreeze", is_flag=True, help="Accept submissions again.")
def freeze(phase: str, config_path: Path, unfreeze: bool) -> None:
    """Stop accepting submissions to PHASE before its end (or, with --unfreeze, resume)."""
    from benchmark.server import services

    config = _load(config_path)
    with _session(config) as session:
        services.freeze_phase(session, config, phase, frozen=not unfreeze)
    click.echo(f"phase {phase!r} {'accepts submissions again' if unfreeze else 'frozen'}")


@server.command("cancel")
@click.argument("submission_id")
@_config_option
def cancel(submission_id: str, config_path: Path) -> None:
    """Cancel a queued or running submission."""
    from benchmark.server import services

    with _session(_load(config_path)) as session:
        services.cancel_submission(session, _host_viewer(), submission_id)
    click.echo(f"submission {submission_id} cancelled")


@server.command("add-baseline")
@click.argument("pred", type=click.Path(exists=True, path_type=Path))
@_config_option
@click.option("--phase", required=True, help="The phase.")
@click.option("--method", required=True, help="Name shown on the leaderboard.")
@click.option("--team", "team_name", default="baselines", show_default=True,
              help="Host team it is filed under (created as a host team when missing).")  # fmt: skip
@click.option("--paper-url", default=None)
@click.option("--code-url", default=None)
def add_baseline(pred: Path, config_path: Path, phase: str, method: str, team_name: str, paper_url: str | None,
                 code_url: str | None) -> None:  # fmt: skip
    """Add the prediction folder or zip PRED as a pinned baseline of a phase (validated and queued)."""
    from benchmark.server import services
    from benchmark.server.storage import ArtefactStore

    config = _load(config_path)
    with _session(config) as session:
        try:
            team = services.get_team(session, team_name)
        except services.NotFound:
            team = services.create_team(session, team_name, is_host=True)
        if not team.privileged:
            raise click.UsageError(f"team {team_name!r} is not a host team; baselines belong to the host")
        try:
            sub = services.accept_submission(session, config, ArtefactStore(config.artefacts), team, phase, pred,
                                             method=method, paper_url=paper_url, code_url=code_url,
                                             is_baseline=True)  # fmt: skip
        except services.Invalid as exc:
            for p in exc.problems:
                click.echo(f"{p['file']}{'' if p['row'] is None else ' row ' + str(p['row'])}: {p['message']}",
                           err=True)  # fmt: skip
            raise
    click.echo(f"baseline {method!r} queued as submission {sub.public_id} ({sub.camera}, phase {phase})")


@server.command("status")
@_config_option
def status(config_path: Path) -> None:
    """Queue length, running jobs and worker heartbeats."""
    from benchmark.server import services

    config = _load(config_path)
    with _session(config) as session:
        st = services.status(session, config)
        failed = services.failed_jobs(session, limit=20)
    q = st["queue"]
    oldest = "" if q["oldest_queued_age_s"] is None else f", oldest waiting {q['oldest_queued_age_s']:.0f} s"
    click.echo(f"evaluator version {st['evaluator_version']}")
    click.echo(f"queued: {q['length']}{oldest}" + "".join(f"\n  {p}: {n}" for p, n in sorted(q["by_phase"].items())))
    for version, n in sorted(q["by_version"].items()):
        if version != st["evaluator_version"]:
            click.echo(f"  warning: {n} queued at evaluator version {version}, which no worker of this config runs")
    click.echo(f"running: {len(st['running'])}")
    for r in st["running"]:
        click.echo(f"  job {r['job']} ({r['phase']}, {r['camera']}) on {r['worker']}, attempt {r['attempts']}, "
                   f"heartbeat {r['heartbeat_age_s']:.0f} s ago")  # fmt: skip
    click.echo(f"workers: {sum(w['alive'] for w in st['workers'])} alive of {len(st['workers'])}")
    for w in st["workers"]:
        state = "alive" if w["alive"] else "stopped" if w["stopped_at"] else "silent"
        click.echo(f"  {w['id']:<40} {state:<7} heartbeat {w['heartbeat_age_s']:.0f} s ago, {w['jobs_done']} done"
                   + (f", on job {w['current_job']}" if w["current_job"] else ""))  # fmt: skip
    click.echo(f"failed jobs (the {len(failed)} most recent; host logs on /host/failures):" if failed
               else "failed jobs: none")  # fmt: skip
    for f in failed:
        click.echo(f"  job {f['job']} submission {f['submission']} ({f['team']}, {f['phase']}, {f['camera']}) "
                   f"failed {f['finished_at']} after {f['attempts']} of {f['max_attempts']}: "
                   f"{f['public_error']}")  # fmt: skip
