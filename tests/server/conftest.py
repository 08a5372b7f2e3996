"""Fixtures of the benchmark-server tests: a private PostgreSQL server, database URLs on both
backends, benchmark TOML files around the ``tiny_tree`` dataset, submissions, and a live uvicorn
server in a subprocess.

``pg_url``         session: a PostgreSQL 15 server of our own on 127.0.0.1 (``initdb`` + ``pg_ctl``,
                   trust auth, a free port, stopped at the end); its URL names the ``postgres`` database.
``db_url``         parametrized ``sqlite`` / ``postgresql``: an EMPTY database (no schema) per test.
``server_config``  factory: ``server_config(database=..., phases=[...], **sections) -> Path`` of a
                   benchmark TOML whose ground truth is ``tiny_tree``, in a fresh folder per call.
``make_submission`` session factory: a valid (or deliberately broken) ``planar-v1`` .zip for tiny_tree
                   (random grasps), or ``labels=True``: the ground-truth labels as ``graspnet-6dof`` (AP > 0).
``live_server``    factory: ``live_server(config_path, workers_inline=0) -> LiveServer`` — migrates the
                   database, runs ``graspnet-planar serve`` in a subprocess on a free port, waits for
                   ``/healthz``, stops it (its whole process group) at teardown.
``bench``          factory: ``bench(config_path) -> Bench`` — ServerConfig, engine, sessions, a store and
                   ``bench.team(name) -> token`` on a migrated database, in this process.

Helpers (import them ``from .conftest import ...``): ``phase(name, **changes)`` and ``DEFAULT_PHASES``,
``write_config`` (module-scoped configs), ``start_live_server``, ``free_port``, ``score_queued(bench)``
(the real worker until the queue is empty), ``new_team(config_path, name) -> token``,
``page_login(client, token)`` and ``csrf_of(html)``.

PostgreSQL binaries: ``/usr/lib/postgresql/15/bin`` (or ``$GRASPNET_PLANAR_PG_BIN``, or any
``/usr/lib/postgresql/*/bin``); ``make test`` installs them, the tests skip only when they are missing.
When the tests run as root, ``initdb``/``pg_ctl`` run as the ``postgres`` (or ``nobody``) user.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import glob
import itertools
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

#: The scenes of ``tiny_tree`` (tests/conftest.py).
TINY_SCENES = [0, 1]

#: A phase open from 2020 to 2099; ``phase(name, **changes)`` derives the others.
_OPEN_PHASE: dict[str, Any] = {
    "name": "open",
    "title": "Open phase",
    "start": dt.datetime(2020, 1, 1, tzinfo=dt.UTC),
    "end": dt.datetime(2099, 1, 1, tzinfo=dt.UTC),
    "scenes": TINY_SCENES,
    "cameras": ["realsense", "kinect"],
    "protocol": "graspnet-1billion-v1",
    "visibility": "public",
    "max_per_day": 5,
    "max_total": 20,
    "row_cap": 1000,
}


def phase(name: str, **changes: Any) -> dict[str, Any]:
    """A phase table for :func:`server_config`: the open public phase with ``changes``."""
    return {**_OPEN_PHASE, "name": name, "title": changes.pop("title", f"Phase {name}"), **changes}


#: The phases of a default test config: public & open, blind & open, closed (ended in 2021).
DEFAULT_PHASES = [
    phase("open", title="Open phase"),
    phase("blind", visibility="blind", title="Blind phase"),
    phase("closed", start=dt.datetime(2020, 1, 1, tzinfo=dt.UTC), end=dt.datetime(2021, 1, 1, tzinfo=dt.UTC)),
]


# ----------------------------------------------------------------------------- TOML writing
def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, dt.datetime):
        return value.astimezone(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML for {value!r}")


def _toml_table(header: str, table: dict[str, Any]) -> str:
    lines = [header] + [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]
    return "\n".join(lines) + "\n"


def write_server_toml(path: Path, doc: dict[str, Any]) -> Path:
    """Write ``{"schema", "benchmark", "server", "queue", "phase": [...]}`` as TOML (temp + rename)."""
    parts = [f"schema = {_toml_value(doc.get('schema', 1))}\n"]
    for section in ("benchmark", "server", "queue"):
        if section in doc:
            parts.append(_toml_table(f"[{section}]", doc[section]))
    parts += [_toml_table("[[phase]]", p) for p in doc.get("phase", [])]
    text = "\n".join(parts)
    tomllib.loads(text)  # our own output must parse
    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


# ----------------------------------------------------------------------------- PostgreSQL
def _pg_bin() -> Path | None:
    candidates = [
        os.environ.get("GRASPNET_PLANAR_PG_BIN", ""),
        "/usr/lib/postgresql/15/bin",
        *sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True),
    ]
    for c in candidates:
        if c and (Path(c) / "initdb").is_file() and (Path(c) / "pg_ctl").is_file():
            return Path(c)
    return None


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    """A private PostgreSQL server on 127.0.0.1 for the session; the URL of its ``postgres`` database."""
    bindir = _pg_bin()
    if bindir is None:
        pytest.skip(
            "PostgreSQL server binaries not found (/usr/lib/postgresql/*/bin/initdb): `make test` "
            "installs them (apt-get install postgresql)"
        )
    as_user: list[str] = []
    owner = None
    if os.geteuid() == 0:  # initdb refuses to run as root
        for name in ("postgres", "nobody"):
            with contextlib.suppress(KeyError):
                owner = pwd.getpwnam(name)
                break
        assert owner is not None, "running as root and neither a 'postgres' nor a 'nobody' user exists"
        as_user = ["runuser", "-u", owner.pw_name, "--"]
    base = Path(tempfile.mkdtemp(prefix="graspnet-planar-pg-"))  # under /tmp: reachable by that user
    data, log = base / "data", base / "server.log"
    if owner is not None:
        os.chown(base, owner.pw_uid, owner.pw_gid)
    port = free_port()
    env = {**os.environ, "LC_ALL": "C", "TZ": "UTC"}

    def run(*args: str) -> None:
        done = subprocess.run([*as_user, *args], env=env, cwd=base, capture_output=True, text=True, check=False)
        if done.returncode:
            tail = log.read_text(errors="replace")[-2000:] if log.exists() else ""
            raise RuntimeError(f"{' '.join(args)} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}\n{tail}")

    try:
        run(str(bindir / "initdb"), "-D", str(data), "-U", "postgres", "-A", "trust", "-E", "UTF8", "--no-sync")
        options = f"-p {port} -c listen_addresses=127.0.0.1 -k {base} -c fsync=off -c max_connections=200"
        run(str(bindir / "pg_ctl"), "-D", str(data), "-l", str(log), "-w", "-t", "60", "-o", options, "start")
    except BaseException:
        shutil.rmtree(base, ignore_errors=True)
        raise
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"
    finally:
        with contextlib.suppress(RuntimeError):
            run(str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop")
        shutil.rmtree(base, ignore_errors=True)


def _pg_admin(url: str, sql: str) -> None:
    import psycopg

    with psycopg.connect(url.replace("postgresql+psycopg://", "postgresql://"), autocommit=True) as conn:
        conn.execute(sql)


@contextlib.contextmanager
def pg_database(pg_url: str) -> Iterator[str]:
    """A fresh empty database on the session's server (dropped afterwards); yields its URL."""
    name = f"t_{uuid.uuid4().hex[:12]}"
    _pg_admin(pg_url, f'CREATE DATABASE "{name}"')
    try:
        yield pg_url.rsplit("/", 1)[0] + f"/{name}"
    finally:
        _pg_admin(pg_url, f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """An empty database (no tables) on SQLite (a file in tmp_path) and on PostgreSQL."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'bench.db'}"
    else:
        with pg_database(request.getfixturevalue("pg_url")) as url:
            yield url


# ----------------------------------------------------------------------------- config files
def write_config(
    folder: Path,
    ground_truth: Path,
    database: str | None = None,
    phases: list[dict[str, Any]] | None = None,
    *,
    benchmark: dict[str, Any] | None = None,
    server: dict[str, Any] | None = None,
    queue: dict[str, Any] | None = None,
) -> Path:
    """Write ``folder/benchmark.toml`` (see :func:`server_config`); returns its path."""
    folder.mkdir(parents=True, exist_ok=True)
    doc = {
        "schema": 1,
        "benchmark": {
            "name": "test-bench",
            "title": "Test benchmark",
            "ground_truth": str(ground_truth),
            **(benchmark or {}),
        },
        "server": {
            "database": database or f"sqlite:///{folder / 'bench.db'}",
            "artefacts": str(folder / "artefacts"),
            "upload_limit_mb": 8,
            "evaluator_version": "",
            **(server or {}),
        },
        "queue": {"heartbeat_s": 1, "job_timeout_s": 30, "max_attempts": 3, **(queue or {})},
        "phase": DEFAULT_PHASES if phases is None else phases,
    }
    return write_server_toml(folder / "benchmark.toml", doc)


@pytest.fixture
def server_config(tiny_tree: Path, tmp_path: Path):
    """Factory: write a benchmark TOML around ``tiny_tree``; returns its path.

    ``server_config(database=None, phases=None, *, benchmark=..., server=..., queue=...)``:
    ``database`` defaults to a SQLite file next to the TOML; ``phases`` to :data:`DEFAULT_PHASES`
    (open / blind / closed; build others with :func:`phase`); ``benchmark``, ``server``, ``queue``
    update those sections (defaults: upload_limit_mb = 8, heartbeat_s = 1, job_timeout_s = 30,
    max_attempts = 3). Each call writes into a fresh folder.
    """
    counter = itertools.count()

    def make(database: str | None = None, phases: list[dict[str, Any]] | None = None, **sections: Any) -> Path:
        return write_config(tmp_path / f"bench{next(counter)}", tiny_tree, database, phases, **sections)

    return make


def database_of(config_path: Path) -> str:
    """The database URL of a benchmark TOML (relative SQLite paths resolved)."""
    from benchmark.server.config import ServerConfig

    return ServerConfig.load(config_path).database


# ----------------------------------------------------------------------------- submissions
@pytest.fixture(scope="session")
def make_submission(tiny_tree: Path, tmp_path_factory: pytest.TempPathFactory):
    """Factory: a ``planar-v1`` submission for tiny_tree; returns its path (a .zip unless ``as_zip=False``).

    ``make_submission(camera="realsense", scenes=(0, 1), *, n=20, seed=0, method="test method",
    drop_views=0, bad_rows=0, as_zip=True, meta=None, labels=False)``: ``n`` random in-image planar
    grasps per view (they score AP 0); ``labels=True`` writes instead the ``n`` best ground-truth
    6-DoF labels per view as ``graspnet-6dof`` (AP ≈ 37 % under graspnet-1billion-v1 with n = 300),
    their scores shuffled by ``seed`` when it is not 0 (a lower AP); ``drop_views`` leaves out that
    many view files, ``bad_rows`` gives that many rows a NaN (both make validation fail);
    ``behind_camera`` adds that many 6-DoF rows per view (``labels=True``) whose fingertips lie behind
    the camera (graspnet-1billion-v1 scores them, with a warning each).
    """
    from benchmark.submission import SubmissionWriter
    from graspnet_planar.grasps import Grasps6D, PlanarGrasps
    from graspnet_planar.sources.graspnet import GraspNetDataset

    dataset = GraspNetDataset(tiny_tree)
    counter = itertools.count()

    def make(
        camera: str = "realsense",
        scenes: tuple[int, ...] | list[int] = (0, 1),
        *,
        n: int = 20,
        seed: int = 0,
        method: str | None = "test method",
        drop_views: int = 0,
        bad_rows: int = 0,
        as_zip: bool = True,
        meta: dict[str, Any] | None = None,
        labels: bool = False,
        behind_camera: int = 0,
    ) -> Path:
        rng = np.random.default_rng(seed)
        out = tmp_path_factory.mktemp("submission") / (f"pred{next(counter)}" + (".zip" if as_zip else ""))
        extra = {**({"method": method} if method else {}), **(meta or {})}
        todo = [(s, v) for s in scenes for v in dataset.view_ids(s, camera)]
        todo = todo[drop_views:]
        if labels:
            with SubmissionWriter(out, "graspnet-6dof", camera=camera, meta=extra) as writer:
                for scene, view in todo:
                    g = Grasps6D.concatenate(list(dataset.view_grasps(scene, camera, view)))
                    g = g[np.argsort(-g.score, kind="stable")[:n]]
                    if seed:
                        g = g.replace(score=rng.uniform(0.0, 1.0, len(g)))
                    if behind_camera:
                        behind = g[:1][np.zeros(behind_camera, dtype=int)]
                        behind = behind.replace(translation=behind.translation * [1.0, 1.0, -1.0])
                        g = Grasps6D.concatenate([g, behind])
                    writer.write_view(scene, camera, view, g)
            return out
        with SubmissionWriter(out, "planar-v1", camera=camera, meta=extra) as writer:
            for i, (scene, view) in enumerate(todo):
                k = dataset.intrinsics(scene, camera)
                u = rng.uniform(0.3, 0.7, n) * k.width
                v = rng.uniform(0.3, 0.7, n) * k.height
                rows = np.stack(
                    [
                        u,
                        v,
                        rng.uniform(0.4, 0.8, n),
                        rng.uniform(20, 80, n),
                        rng.uniform(10, 30, n),
                        rng.uniform(-np.pi / 2, np.pi / 2, n),
                        rng.uniform(0, 1, n),
                    ],
                    axis=1,
                )
                if i == 0 and bad_rows:
                    rows[:bad_rows, 2] = np.nan
                if bad_rows:  # raw rows: the typed grasps refuse NaN themselves
                    writer.write_view(scene, camera, view, rows)
                    continue
                grasps = PlanarGrasps(
                    u=rows[:, 0],
                    v=rows[:, 1],
                    d=rows[:, 2],
                    w=rows[:, 3],
                    h=rows[:, 4],
                    theta=rows[:, 5],
                    score=rows[:, 6],
                )
                writer.write_view(scene, camera, view, grasps, intrinsics=k)
        return out

    return make


# ----------------------------------------------------------------------------- in-process server parts
@dataclass
class Bench:
    """A migrated benchmark database and its config, used in this process."""

    config_path: Path
    config: Any  # benchmark.server.config.ServerConfig
    engine: Any
    sessions: Any  # sessionmaker
    store: Any  # ArtefactStore
    tokens: dict[str, str] = field(default_factory=dict)

    def team(self, name: str, *, is_admin: bool = False, is_host: bool = False) -> str:
        """Create a team and return a fresh API token of it."""
        from benchmark.server import services

        with self.sessions() as session, session.begin():
            team = services.create_team(session, name, is_admin=is_admin, is_host=is_host)
            token = services.issue_token(session, team)
        self.tokens[name] = token
        return token


@pytest.fixture
def bench() -> Iterator[Any]:
    """Factory: ``bench(config_path) -> Bench`` on the config's database, migrated to head."""
    made: list[Bench] = []

    def make(config_path: Path) -> Bench:
        from benchmark.server import db
        from benchmark.server.config import ServerConfig
        from benchmark.server.storage import ArtefactStore

        config = ServerConfig.load(config_path)
        db.upgrade(config.database)
        engine = db.make_engine(config.database)
        b = Bench(config_path, config, engine, db.session_factory(engine), ArtefactStore(config.artefacts))
        made.append(b)
        return b

    yield make
    for b in made:
        b.engine.dispose()


# ----------------------------------------------------------------------------- live server
@dataclass
class LiveServer:
    """``graspnet-planar serve`` running in a subprocess."""

    url: str
    config_path: Path
    process: subprocess.Popen[bytes]
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 20.0) -> None:
        """SIGTERM to the server's process group (the server and its inline workers); SIGKILL to
        whatever is left of the group after ``timeout`` seconds."""
        group = self.process.pid  # start_new_session: the group id is the server's pid
        with contextlib.suppress(ProcessLookupError):
            os.killpg(group, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.process.poll()
            try:
                os.killpg(group, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(group, signal.SIGKILL)
        self.process.wait(timeout)


def start_live_server(
    config_path: Path, *, workers_inline: int = 0, log_path: Path | None = None, startup_s: float = 90.0
) -> LiveServer:
    """Migrate the config's database, start ``graspnet-planar serve`` on a free port, wait for /healthz."""
    import httpx

    from benchmark.server import db

    db.upgrade(database_of(config_path))
    port = free_port()
    log_path = log_path or Path(config_path).with_name(f"serve-{port}.log")
    args = [
        sys.executable,
        "-c",
        "from graspnet_planar.cli import main; main()",
        "serve",
        "--config",
        str(config_path),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--workers-inline",
        str(workers_inline),
    ]
    with open(log_path, "wb") as log:
        process = subprocess.Popen(
            args,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    server = LiveServer(f"http://127.0.0.1:{port}", Path(config_path), process, log_path)
    deadline = time.monotonic() + startup_s
    while True:
        if process.poll() is not None:
            raise RuntimeError(f"the server exited with {process.returncode}:\n{server.log()[-4000:]}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(server.url + "/healthz", timeout=2.0).status_code == 200:
                return server
        if time.monotonic() > deadline:
            server.stop()
            raise RuntimeError(f"the server did not answer /healthz in {startup_s:g} s:\n{server.log()[-4000:]}")
        time.sleep(0.2)


@pytest.fixture
def live_server() -> Iterator[Any]:
    """Factory: ``live_server(config_path, workers_inline=0) -> LiveServer``; stopped at teardown."""
    started: list[LiveServer] = []

    def make(config_path: Path, *, workers_inline: int = 0) -> LiveServer:
        server = start_live_server(config_path, workers_inline=workers_inline)
        started.append(server)
        return server

    yield make
    for server in started:
        server.stop()


def score_queued(b: Bench) -> int:
    """Score every queued job of ``b`` with the real worker loop (``run_worker(until_empty=True)``, a
    scoring child process per job); returns how many it handled."""
    from benchmark.server.worker import run_worker

    return run_worker(b.config, worker_id="test-worker", until_empty=True, poll_s=0.1)


def csrf_of(html: str) -> str:
    """The CSRF token of the first form on a page."""
    import re

    found = re.search(r'name="csrf" value="([^"]+)"', html)
    assert found, "no CSRF field on the page"
    return found.group(1)


def page_login(client: Any, token: str) -> Any:
    """Log a TestClient in through the /login form (as a browser does); returns the POST's response."""
    form = client.get("/login")
    assert form.status_code == 200
    response = client.post(
        "/login", data={"token": token, "csrf": csrf_of(form.text), "next": "/submissions"}, follow_redirects=False
    )
    assert response.status_code == 303, response.text
    return response


def new_team(config_path: Path, name: str, *, is_host: bool = False) -> str:
    """Create a team in the (migrated) database of a benchmark TOML; returns a token of it."""
    from benchmark.server import db, services
    from benchmark.server.config import ServerConfig

    config = ServerConfig.load(config_path)
    engine = db.make_engine(config.database)
    try:
        with db.session_factory(engine)() as session:
            team = services.create_team(session, name, is_host=is_host)
            return services.issue_token(session, team)
    finally:
        engine.dispose()
