"""The benchmark definition: one versioned TOML file read into frozen dataclasses.

The file names the challenge, its ground-truth tree (never served), the database and artefact
folder, the queue's timing, and its phases (time window, scenes, cameras, protocol, visibility,
quotas, row cap). Every key is checked: unknown keys get a did-you-mean, wrong types and values
out of range name the key, and relative paths are relative to the TOML file. Reference:
``docs/server.md`` ("Benchmark TOML").

Example::

    schema = 1
    [benchmark]
    name = "graspnet-planar-demo"
    title = "GraspNet-Planar demo challenge"
    ground_truth = "data/graspnet"
    [server]
    database = "sqlite:///server-data/bench.db"
    artefacts = "server-data/artefacts"
    [[phase]]
    name = "test"
    start = 2026-12-01T00:00:00Z
    end = 2027-03-01T00:00:00Z
    split = "test"
    cameras = ["realsense", "kinect"]
    protocol = "graspnet-planar-v1"
"""

from __future__ import annotations

import dataclasses
import datetime
import difflib
import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmark.protocol import PROTOCOLS, Protocol, get_protocol
from benchmark.submission import LIMITS
from graspnet_planar.errors import ConfigError
from graspnet_planar.sources.graspnet import CAMERAS, SPLITS
from graspnet_planar.tomlconfig import key_hint, read_toml

__all__ = ["CONFIG_SCHEMA", "NotifyConfig", "PhaseConfig", "QueueConfig", "ServerConfig", "derived_evaluator_version"]

#: The ``schema`` this code reads.
CONFIG_SCHEMA = 1

_SLUG = re.compile(r"^[a-z0-9][a-z0-9_-]{0,62}$")
_VISIBILITY = ("public", "blind")


def derived_evaluator_version(
    protocols: list[str] | tuple[str, ...], scene_sets: list[tuple[int, ...]] | tuple[tuple[int, ...], ...] = ()
) -> str:
    """``"<benchmark package version>+<protocol names>[+scenes.<digest>]"``.

    Changes when the scorer, a protocol, or the scenes scored by a phase change (``scene_sets``: each
    phase's ``(protocol, scenes)`` is what makes its results comparable; the digest is the first 8 hex
    digits of a SHA-256 over the sorted set of those pairs, given as ``protocols[i]`` with
    ``scene_sets[i]``). Results of one version were therefore computed over the same scenes.
    """
    from benchmark import __version__

    version = f"{__version__}+{'+'.join(sorted(set(protocols)))}"
    if scene_sets:
        pairs = sorted({(p, tuple(sorted(s))) for p, s in zip(protocols, scene_sets, strict=True)})
        digest = hashlib.sha256(json.dumps(pairs).encode()).hexdigest()[:8]
        version += f"+scenes.{digest}"
    return version


@dataclass(frozen=True)
class PhaseConfig:
    """One phase of the challenge.

    Attributes
    ----------
    name : str
        Slug used in URLs (``[a-z0-9][a-z0-9_-]*``).
    title : str
    start, end : datetime.datetime
        The submission window, timezone-aware UTC; open when ``start <= now < end``.
    split : str
        The split label written into reports: a name of ``SPLITS`` or ``"custom"`` for explicit scenes.
    scenes : tuple of int
        The scored scenes.
    cameras : tuple of str
        Cameras accepted; each has its own leaderboard.
    protocol : str
        Name of a protocol of :data:`benchmark.protocol.PROTOCOLS`.
    visibility : {"public", "blind"}
        Blind: scores are hidden from everyone but the host until the phase is revealed.
    max_per_day, max_total : int
        Submissions per team per UTC day and in total (failed and cancelled ones not counted).
    row_cap : int
        Most rows per view file (at most the evaluator's own cap).
    """

    name: str
    title: str
    start: datetime.datetime
    end: datetime.datetime
    split: str
    scenes: tuple[int, ...]
    cameras: tuple[str, ...]
    protocol: str
    visibility: str = "public"
    max_per_day: int = 5
    max_total: int = 100
    row_cap: int = LIMITS.row_cap

    @property
    def blind(self) -> bool:
        """Scores hidden until the host reveals the phase."""
        return self.visibility == "blind"

    @property
    def protocol_object(self) -> Protocol:
        """The :class:`~benchmark.protocol.Protocol` named by ``protocol``."""
        return get_protocol(self.protocol)

    def is_open(self, now: datetime.datetime) -> bool:
        """Whether ``now`` (aware) lies in ``[start, end)``."""
        return self.start <= now < self.end


@dataclass(frozen=True)
class QueueConfig:
    """Timing of the job queue (seconds).

    Attributes
    ----------
    heartbeat_s : float
        A worker renews its job's lease this often.
    job_timeout_s : float
        A running job whose last heartbeat is older than this lost its worker: it is requeued (or
        failed after ``max_attempts``). Several heartbeats long, so a busy machine is not mistaken
        for a dead one.
    max_attempts : int
        Tries of one job (scorer crashes, lost workers) before it fails for good.
    max_runtime_s : float
        A scoring run longer than this is stopped and counts as a failed attempt.
    memory_limit_mb : int
        Address-space limit of the scoring child process (``RLIMIT_AS``); 0 = none.
    gt_cache_mb : int
        Memory bound (MiB) of the scenes' ground truth a worker's scoring process keeps between
        jobs (LRU by bytes; reloaded when the tree's files change). 0: a fresh scoring process
        per job, loading the ground truth each time.
    child_max_jobs : int
        With ``gt_cache_mb`` > 0, the scoring process is replaced after this many jobs.
    """

    heartbeat_s: float = 10.0
    job_timeout_s: float = 120.0
    max_attempts: int = 3
    max_runtime_s: float = 4 * 3600.0
    memory_limit_mb: int = 0
    gt_cache_mb: int = 2048
    child_max_jobs: int = 200


@dataclass(frozen=True)
class NotifyConfig:
    """How the host is told that a job failed for good (``[notify]``; off by default).

    Attributes
    ----------
    command : tuple of str
        A program and its arguments, run with the failure as JSON on stdin and as
        ``GRASPNET_PLANAR_*`` environment variables (empty: none).
    webhook_url : str
        An http(s) URL that gets the failure as a JSON ``POST`` (empty: none).
    timeout_s : float
        Longest wait for the command or the webhook; a failed notification is logged, never raised.
    """

    command: tuple[str, ...] = ()
    webhook_url: str = ""
    timeout_s: float = 10.0

    @property
    def enabled(self) -> bool:
        """A command or a webhook is configured."""
        return bool(self.command or self.webhook_url)


@dataclass(frozen=True)
class ServerConfig:
    """The whole benchmark definition (see the module docstring; load with :meth:`load`).

    Attributes
    ----------
    name, title : str
        The challenge's slug and title.
    ground_truth : Path
        The GraspNet-layout tree scored against; never served.
    database : str
        SQLAlchemy URL; a relative SQLite path is resolved against the TOML file's folder.
    artefacts : Path
        Folder of the immutable uploads (by SHA-256).
    upload_limit_mb : int
        Largest upload, MiB.
    evaluator_version : str
        Recorded on every job and result; the leaderboard shows results of this version only.
        Derived (:func:`derived_evaluator_version`) when the TOML leaves it empty.
    queue : QueueConfig
    phases : tuple of PhaseConfig
    notify : NotifyConfig
        Failure notifications (``[notify]``: ``command``, ``webhook_url``, ``timeout_s``).
    path : Path or None
        The TOML file it was read from.
    """

    name: str
    title: str
    ground_truth: Path
    database: str
    artefacts: Path
    upload_limit_mb: int = 512
    evaluator_version: str = ""
    queue: QueueConfig = field(default_factory=QueueConfig)
    phases: tuple[PhaseConfig, ...] = ()
    notify: NotifyConfig = field(default_factory=NotifyConfig)
    path: Path | None = None

    @property
    def upload_limit_bytes(self) -> int:
        """``upload_limit_mb`` in bytes."""
        return self.upload_limit_mb * 2**20

    def phase(self, name: str) -> PhaseConfig:
        """A phase by name.

        Raises
        ------
        ConfigError
            No such phase (the known names are listed).
        """
        for phase in self.phases:
            if phase.name == name:
                return phase
        raise ConfigError(f"unknown phase {name!r}; phases: {', '.join(p.name for p in self.phases)}")

    @property
    def is_sqlite(self) -> bool:
        """The database is an SQLite file (the embedded default)."""
        return self.database.startswith("sqlite")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ServerConfig:
        """Read and check a benchmark TOML file.

        Raises
        ------
        ConfigError
            Missing file, bad TOML, ``schema`` missing or unknown, unknown keys (with a
            did-you-mean), wrong types, values out of range; the message names the file and key.
        """
        path = Path(path)
        data = read_toml(path, "benchmark config")
        return cls.from_dict(data, base_dir=path.resolve().parent, source=str(path))

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], *, base_dir: str | os.PathLike[str], source: str = "config"
    ) -> ServerConfig:
        """Build from parsed TOML; relative paths are resolved against ``base_dir``."""
        return _Parser(source, Path(base_dir)).config(data)

    def with_changes(self, **changes: Any) -> ServerConfig:
        """A copy with some fields replaced (tests, CLI overrides)."""
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------- parsing
_TOP = ("schema", "benchmark", "server", "queue", "phase", "notify")
_NOTIFY = ("command", "webhook_url", "timeout_s")
_BENCHMARK = ("name", "title", "ground_truth")
_SERVER = ("database", "artefacts", "upload_limit_mb", "evaluator_version")
_QUEUE = tuple(f.name for f in dataclasses.fields(QueueConfig))
_PHASE = ("name", "title", "start", "end", "split", "scenes", "cameras", "protocol", "visibility", "max_per_day",
          "max_total", "row_cap")  # fmt: skip


class _Parser:
    def __init__(self, source: str, base: Path) -> None:
        self.source, self.base = source, base

    def fail(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self.source}: {key}: {message}")

    def keys(self, table: dict[str, Any], known: tuple[str, ...], where: str) -> None:
        for key in table:
            if key not in known:
                name = f"{where}.{key}" if where else key
                raise ConfigError(f"{self.source}: unknown key {name!r}{key_hint(key, known)}")

    def table(self, data: dict[str, Any], key: str) -> dict[str, Any]:
        value = data.get(key, {})
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table [{key}], got {value!r}")
        return value

    def string(self, table: dict[str, Any], key: str, where: str, default: str | None = None) -> str:
        value = table.get(key, default)
        if value is None:
            raise self.fail(f"{where}.{key}", "required")
        if not isinstance(value, str):
            raise self.fail(f"{where}.{key}", f"expected a string, got {value!r}")
        return value

    def integer(
        self, table: dict[str, Any], key: str, where: str, default: int, low: int, high: int | None = None
    ) -> int:
        value = table.get(key, default)
        if type(value) is not int:
            raise self.fail(f"{where}.{key}", f"expected an integer, got {value!r}")
        if value < low or (high is not None and value > high):
            bounds = f">= {low}" if high is None else f"in [{low}, {high}]"
            raise self.fail(f"{where}.{key}", f"must be {bounds}, got {value}")
        return value

    def number(self, table: dict[str, Any], key: str, where: str, default: float) -> float:
        value = table.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(f"{where}.{key}", f"expected a number, got {value!r}")
        if not value > 0:
            raise self.fail(f"{where}.{key}", f"must be positive, got {value}")
        return float(value)

    def path(self, value: str) -> Path:
        p = Path(value).expanduser()
        return p if p.is_absolute() else self.base / p

    def database(self, url: str) -> str:
        if url.startswith("sqlite:///") and not url.startswith("sqlite:////"):
            rest = url[len("sqlite:///") :]
            if rest and rest != ":memory:" and not rest.startswith("file:"):
                return f"sqlite:///{self.path(rest)}"
        if not re.match(r"^(sqlite|postgresql)(\+\w+)?://", url):
            raise self.fail("server.database", f"expected a sqlite:/// or postgresql+psycopg:// URL, got {url!r}")
        return url

    def when(self, table: dict[str, Any], key: str, where: str) -> datetime.datetime:
        value = table.get(key)
        if value is None:
            raise self.fail(f"{where}.{key}", "required (a TOML date-time with a zone, e.g. 2026-12-01T00:00:00Z)")
        if isinstance(value, str):
            try:
                value = datetime.datetime.fromisoformat(value)
            except ValueError:
                raise self.fail(f"{where}.{key}", f"not a date-time: {value!r}") from None
        if not isinstance(value, datetime.datetime):
            raise self.fail(f"{where}.{key}", f"expected a date-time such as 2026-12-01T00:00:00Z, got {value!r}")
        if value.tzinfo is None:
            raise self.fail(f"{where}.{key}", f"{value.isoformat()} has no time zone; append Z for UTC")
        return value.astimezone(datetime.UTC)

    def phase(self, table: Any, index: int) -> PhaseConfig:
        where = f"phase[{index}]"
        if not isinstance(table, dict):
            raise self.fail(where, f"expected a table [[phase]], got {table!r}")
        self.keys(table, _PHASE, where)
        name = self.string(table, "name", where)
        if not _SLUG.match(name):
            raise self.fail(f"{where}.name", f"{name!r} is not a slug (lower-case letters, digits, - and _)")
        where = f"phase {name!r}"
        start, end = self.when(table, "start", where), self.when(table, "end", where)
        if not start < end:
            raise self.fail(f"{where}.end", f"{end.isoformat()} is not after start {start.isoformat()}")
        if ("split" in table) == ("scenes" in table):
            raise self.fail(where, "give exactly one of split (a split name) or scenes (a list of scene ids)")
        if "split" in table:
            split = self.string(table, "split", where)
            if split not in SPLITS:
                close = difflib.get_close_matches(split, list(SPLITS), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise self.fail(f"{where}.split", f"unknown split {split!r} (known: {', '.join(SPLITS)}){hint}")
            scenes = tuple(SPLITS[split])
        else:
            raw = table["scenes"]
            if not isinstance(raw, list) or not raw or not all(type(s) is int and 0 <= s <= 9999 for s in raw):
                raise self.fail(f"{where}.scenes", f"expected a non-empty list of scene ids 0-9999, got {raw!r}")
            if len(set(raw)) != len(raw):
                raise self.fail(f"{where}.scenes", "lists a scene twice")
            split, scenes = "custom", tuple(sorted(raw))
        cameras = table.get("cameras", list(CAMERAS))
        if not isinstance(cameras, list) or not cameras or any(c not in CAMERAS for c in cameras):
            raise self.fail(f"{where}.cameras", f"expected a non-empty list of {' / '.join(CAMERAS)}, got {cameras!r}")
        if len(set(cameras)) != len(cameras):
            raise self.fail(f"{where}.cameras", "lists a camera twice")
        protocol = self.string(table, "protocol", where)
        if protocol not in PROTOCOLS:
            raise self.fail(f"{where}.protocol", f"unknown protocol {protocol!r}; known: {', '.join(PROTOCOLS)}")
        visibility = self.string(table, "visibility", where, "public")
        if visibility not in _VISIBILITY:
            raise self.fail(f"{where}.visibility", f"expected one of {', '.join(_VISIBILITY)}, got {visibility!r}")
        return PhaseConfig(
            name=name,
            title=self.string(table, "title", where, name),
            start=start,
            end=end,
            split=split,
            scenes=scenes,
            cameras=tuple(cameras),
            protocol=protocol,
            visibility=visibility,
            max_per_day=self.integer(table, "max_per_day", where, 5, 0),
            max_total=self.integer(table, "max_total", where, 100, 0),
            row_cap=self.integer(table, "row_cap", where, LIMITS.row_cap, 1, LIMITS.row_cap),
        )

    def config(self, data: dict[str, Any]) -> ServerConfig:
        self.keys(data, _TOP, "")
        if "schema" not in data:
            raise self.fail("schema", f"required (schema = {CONFIG_SCHEMA} at the top of the file)")
        if type(data["schema"]) is not int or data["schema"] != CONFIG_SCHEMA:
            raise self.fail("schema", f"this toolkit reads schema {CONFIG_SCHEMA}, got {data['schema']!r}")
        bench, server, queue = self.table(data, "benchmark"), self.table(data, "server"), self.table(data, "queue")
        self.keys(bench, _BENCHMARK, "benchmark")
        self.keys(server, _SERVER, "server")
        self.keys(queue, _QUEUE, "queue")
        notify = self.table(data, "notify")
        self.keys(notify, _NOTIFY, "notify")
        command = notify.get("command", [])
        if isinstance(command, str):
            command = [command]
        if not isinstance(command, list) or not all(isinstance(c, str) and c for c in command):
            raise self.fail("notify.command", f"expected a list of strings (program and arguments), got {command!r}")
        webhook = self.string(notify, "webhook_url", "notify", "")
        if webhook and not webhook.startswith(("http://", "https://")):
            raise self.fail("notify.webhook_url", f"expected an http(s) URL, got {webhook!r}")
        notify_config = NotifyConfig(command=tuple(command), webhook_url=webhook,
                                     timeout_s=self.number(notify, "timeout_s", "notify", 10.0))  # fmt: skip
        name = self.string(bench, "name", "benchmark")
        if not _SLUG.match(name):
            raise self.fail("benchmark.name", f"{name!r} is not a slug (lower-case letters, digits, - and _)")
        defaults = QueueConfig()
        queue_config = QueueConfig(
            heartbeat_s=self.number(queue, "heartbeat_s", "queue", defaults.heartbeat_s),
            job_timeout_s=self.number(queue, "job_timeout_s", "queue", defaults.job_timeout_s),
            max_attempts=self.integer(queue, "max_attempts", "queue", defaults.max_attempts, 1),
            max_runtime_s=self.number(queue, "max_runtime_s", "queue", defaults.max_runtime_s),
            memory_limit_mb=self.integer(queue, "memory_limit_mb", "queue", defaults.memory_limit_mb, 0),
            gt_cache_mb=self.integer(queue, "gt_cache_mb", "queue", defaults.gt_cache_mb, 0),
            child_max_jobs=self.integer(queue, "child_max_jobs", "queue", defaults.child_max_jobs, 1),
        )
        if queue_config.job_timeout_s < 2 * queue_config.heartbeat_s:
            raise self.fail("queue.job_timeout_s", f"{queue_config.job_timeout_s:g} s is under two heartbeats "
                            f"({queue_config.heartbeat_s:g} s each): live workers would lose their jobs")  # fmt: skip
        phases_raw = data.get("phase", [])
        if not isinstance(phases_raw, list) or not phases_raw:
            raise self.fail("phase", "at least one [[phase]] table is required")
        phases = tuple(self.phase(p, i) for i, p in enumerate(phases_raw))
        names = [p.name for p in phases]
        if dupes := sorted({n for n in names if names.count(n) > 1}):
            raise self.fail("phase", f"phase names must be unique: {', '.join(dupes)} repeated")
        version = self.string(server, "evaluator_version", "server", "").strip()
        return ServerConfig(
            name=name,
            title=self.string(bench, "title", "benchmark", name),
            ground_truth=self.path(self.string(bench, "ground_truth", "benchmark")),
            database=self.database(self.string(server, "database", "server", "sqlite:///server-data/bench.db")),
            artefacts=self.path(self.string(server, "artefacts", "server", "server-data/artefacts")),
            upload_limit_mb=self.integer(server, "upload_limit_mb", "server", 512, 1),
            evaluator_version=version or derived_evaluator_version([p.protocol for p in phases],
                                                                    [p.scenes for p in phases]),
            queue=queue_config,
            phases=phases,
            notify=notify_config,
            path=None if self.source == "config" else Path(self.source),
        )
