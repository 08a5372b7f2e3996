"""Every rule of the benchmark server, as plain functions shared by the web app, the CLI and the worker.

Functions take a SQLAlchemy ``Session`` (request-side) or a ``sessionmaker`` (worker-side: each
call is one short transaction of its own) and the :class:`~benchmark.server.config.ServerConfig`.
Functions that change the database commit their own transaction (any transaction open on the
session is committed first); they raise the typed errors of :mod:`benchmark.server.errors`,
re-exported here, whose ``status`` is the HTTP status to answer with.

Rules in one place:

- **Visibility.** A team sees only its own submissions; another team's id answers 404 (as if it did
  not exist). Host and admin teams see everything. In a blind phase nobody but the host sees a
  score (own submissions included) until :func:`reveal_phase`; host logs are host-only always.
- **Quotas.** Per team and phase: submissions created in the current UTC day and in total whose
  status is not ``failed`` or ``cancelled``; baselines do not count. The check and the insert are
  one transaction (SQLite ``BEGIN IMMEDIATE``; PostgreSQL ``SELECT team ... FOR UPDATE``).
- **Queue.** Jobs live in the ``jobs`` table. A worker claims the oldest highest-priority queued job
  of *its* evaluator version (PostgreSQL ``FOR UPDATE SKIP LOCKED``; SQLite ``BEGIN IMMEDIATE``)
  and gets a random lease; heartbeats, completion and failure only act while the lease is still
  the job's (fencing: a worker that lost its job can never overwrite the new owner's work). Jobs
  without a heartbeat for ``queue.job_timeout_s`` are requeued, and failed after
  ``queue.max_attempts``. A submission's status follows its latest job.
- **Results** are keyed by (submission, evaluator version) and written once; a re-run at a new
  evaluator version adds a row, keeping the history. Leaderboards show the configured
  evaluator version only (never a mix).
- **Leaderboards.** Per phase and camera: each non-host team's best finished submission by overall
  AP; ties go to the earlier submission. Baselines are pinned: every baseline is listed where its
  score puts it, marked ``baseline``, without a rank (ranks count teams only).

CHANGES for S-web (signatures beyond the shared contract; the contract's calls all work as written):

- ``accept_submission``'s upload may also be a :class:`~benchmark.server.storage.PendingUpload`
  (from ``store.begin(limit)`` + ``write(chunk)`` in an async handler: the cap is enforced while
  writing), a path to a zip or folder, an iterable of ``bytes`` or a binary file object.
- ``quota_status``/``phase_view``/``list_phases``/``leaderboard``/``status`` take ``now=`` for tests.
- ``complete_job``/``fail_job``/``heartbeat``/``release_job`` return True while the lease held.
- Extra helpers: ``phase_view``, ``list_phases``, ``me_view``, ``get_team``, ``list_teams``,
  ``revoke_tokens``, ``scores_visible``, ``leaderboard_csv``, ``submission_report``.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import io
import json
import logging
import os
import re
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from benchmark.server.auth import TOKEN_PREFIX, constant_time_equal, hash_token, new_token, token_prefix
from benchmark.server.config import PhaseConfig, ServerConfig
from benchmark.server.db import (
    Job,
    PhaseState,
    Result,
    Submission,
    Team,
    Token,
    Worker,
    end_autobegun,
    utcnow,
    write_transaction,
)
from benchmark.server.errors import (
    Conflict,
    Forbidden,
    Invalid,
    NotFound,
    PhaseClosed,
    QuotaExceeded,
    ServiceError,
    TooLarge,
    Unauthorized,
)
from benchmark.server.storage import ArtefactStore, PendingUpload, iter_file, zip_folder
from graspnet_planar.errors import SubmissionError
from graspnet_planar.sources.graspnet import SPLITS

__all__ = [
    "ClaimedJob", "Conflict", "Forbidden", "Invalid", "NotFound", "PhaseClosed", "QuotaExceeded", "ServiceError",
    "TooLarge", "Unauthorized", "accept_submission", "authenticate", "cancel_submission", "claim_job", "comparable",
    "complete_job", "configured_phase", "create_team", "fail_job", "fail_retired_jobs", "failed_jobs", "freeze_phase",
    "get_submission", "get_team", "heartbeat", "issue_token", "leaderboard", "leaderboard_columns", "leaderboard_csv",
    "list_phases", "list_submissions", "list_teams", "me_view", "metrics_from_report", "notify_failure",
    "phase_or_404", "phase_view", "quota_status", "register_worker", "release_job", "requeue_stale", "rerun",
    "retired_error", "reveal_phase", "revoke_tokens", "scores_visible", "status", "submission_report",
    "submission_view", "submissions_for_host", "worker_heartbeat", "worker_stopped",
]  # fmt: skip

log = logging.getLogger(__name__)

_TEAM_NAME = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9 ._-]{0,62}[A-Za-z0-9._-])?$")
#: A submission's public id: 32 lowercase hex digits (the one pattern; the app checks ids with it too).
PUBLIC_ID_PATTERN = re.compile(r"^[0-9a-f]{32}$")
_SPLIT_ORDER = ("test_seen", "test_similar", "test_novel")
_SPLIT_TITLES = {"all": "All", "test_seen": "Seen", "test_similar": "Similar", "test_novel": "Novel"}
_METRICS = ("AP", "AP0.8", "AP0.4")
_PRIMARY = "all/AP"
_RERUN_PRIORITY = -1
_HOST_LOG_LIMIT = 256 * 1024  # characters of host log kept per job (the newest)
_LAST_USED_EVERY = datetime.timedelta(seconds=60)
_UPLOAD_NAME = "upload.zip"


def _now(now: datetime.datetime | None) -> datetime.datetime:
    if now is None:
        return utcnow()
    if now.tzinfo is None:
        raise ValueError("now must be timezone-aware")
    return now.astimezone(datetime.UTC)


def _iso(value: datetime.datetime | None) -> str | None:
    return None if value is None else value.astimezone(datetime.UTC).isoformat(timespec="seconds")


def _is_pg(session: Session) -> bool:
    return session.get_bind().dialect.name == "postgresql"


# ----------------------------------------------------------------------------- accounts
def create_team(session: Session, name: str, *, is_admin: bool = False, is_host: bool = False) -> Team:
    """Create a team.

    Raises
    ------
    Invalid
        The name is not 1-64 letters, digits, spaces, ``.``, ``_`` or ``-`` (starting with a letter or digit).
    Conflict
        A team of that name exists.
    """
    if not isinstance(name, str) or not _TEAM_NAME.match(name):
        raise Invalid(f"team name {name!r} is not allowed", [{"file": "team", "row": None, "message":
                      "1-64 letters, digits, spaces, '.', '_' or '-', starting with a letter or digit"}])  # fmt: skip
    try:
        with write_transaction(session):
            if session.scalar(select(Team.id).where(Team.name == name)) is not None:
                raise Conflict(f"a team named {name!r} exists")
            team = Team(name=name, is_admin=is_admin, is_host=is_host, created_at=utcnow())
            session.add(team)
    except IntegrityError:
        raise Conflict(f"a team named {name!r} exists") from None
    log.info("team %r created (admin=%s, host=%s)", name, is_admin, is_host)
    return team


def get_team(session: Session, name: str) -> Team:
    """A team by name (NotFound when missing)."""
    team = session.scalar(select(Team).where(Team.name == name))
    if team is None:
        raise NotFound(f"no team named {name!r}")
    return team


def list_teams(session: Session) -> list[Team]:
    """Every team, by name."""
    return list(session.scalars(select(Team).order_by(Team.name)))


def issue_token(session: Session, team: Team) -> str:
    """A new API token for ``team``; returns the plaintext (shown once), stores only its SHA-256."""
    token = new_token()
    with write_transaction(session):
        session.add(Token(team_id=team.id, sha256=hash_token(token), prefix=token_prefix(token), created_at=utcnow()))
    log.info("token %s… issued to team %r", token_prefix(token), team.name)
    return token


def revoke_tokens(session: Session, team: Team, prefix: str | None = None) -> int:
    """Revoke the team's tokens (those starting with ``prefix``, or all); returns how many."""
    now = utcnow()
    with write_transaction(session):
        q = update(Token).where(Token.team_id == team.id, Token.revoked_at.is_(None))
        if prefix is not None:
            q = q.where(Token.prefix == token_prefix(prefix))
        n = session.execute(q.values(revoked_at=now)).rowcount  # type: ignore[attr-defined]
    return int(n)


def authenticate(session: Session, token: str | None) -> Team:
    """The team of an API token.

    Raises
    ------
    Unauthorized
        No token, a malformed one, an unknown one or a revoked one (the message does not say which
        of the last three).
    """
    if not token:
        raise Unauthorized("missing API token (send 'Authorization: Bearer <token>')")
    if not token.startswith(TOKEN_PREFIX) or len(token) > 128:
        raise Unauthorized("invalid API token")
    digest = hash_token(token)
    row = session.scalar(select(Token).where(Token.sha256 == digest))
    if row is None or row.revoked_at is not None or not constant_time_equal(row.sha256, digest):
        raise Unauthorized("invalid API token")
    team = session.get(Team, row.team_id)
    if team is None:
        raise Unauthorized("invalid API token")
    now = utcnow()
    if row.last_used_at is None or now - row.last_used_at > _LAST_USED_EVERY:
        with write_transaction(session):
            session.execute(update(Token).where(Token.id == row.id).values(last_used_at=now))
    return team


# ----------------------------------------------------------------------------- phases
def phase_or_404(config: ServerConfig, name: str) -> PhaseConfig:
    """The phase named ``name`` (NotFound when there is none)."""
    for phase in config.phases:
        if phase.name == name:
            return phase
    raise NotFound(f"no phase {name!r}")


def configured_phase(config: ServerConfig, name: str) -> PhaseConfig | None:
    """The phase named ``name``, or None when the config no longer has it (a *retired* phase)."""
    return next((p for p in config.phases if p.name == name), None)


def retired_error(phase: str) -> str:
    """What a participant reads on a job of a phase the host removed from the config."""
    return (f"phase {phase!r} was retired by the host (it is no longer part of this benchmark), so this "
            "submission will not be scored; ask the host if you expected it to be")  # fmt: skip


def _phase(config: ServerConfig, phase: PhaseConfig | str) -> PhaseConfig:
    return phase if isinstance(phase, PhaseConfig) else phase_or_404(config, phase)


def _state(session: Session, phase: PhaseConfig) -> PhaseState | None:
    return session.get(PhaseState, phase.name)


def scores_visible(session: Session, phase: PhaseConfig, viewer: Team | None) -> bool:
    """Whether ``viewer`` may see scores of ``phase``: public phases, revealed blind phases, or the host."""
    if not phase.blind or (viewer is not None and viewer.privileged):
        return True
    state = _state(session, phase)
    return state is not None and state.revealed_at is not None


def phase_view(
    session: Session, config: ServerConfig, phase: PhaseConfig | str, *, now: datetime.datetime | None = None
) -> dict[str, Any]:
    """JSON-able description of a phase: window, open now, cameras, protocol, blind/revealed, scenes."""
    phase, now = _phase(config, phase), _now(now)
    state = _state(session, phase)
    revealed = state is not None and state.revealed_at is not None
    return {
        "name": phase.name, "title": phase.title, "start": _iso(phase.start), "end": _iso(phase.end),
        "open": phase.is_open(now) and not (state is not None and state.frozen),
        "frozen": bool(state is not None and state.frozen), "split": phase.split, "scenes": list(phase.scenes),
        "cameras": list(phase.cameras), "protocol": phase.protocol, "visibility": phase.visibility,
        "revealed": revealed, "scores_hidden": phase.blind and not revealed, "max_per_day": phase.max_per_day,
        "max_total": phase.max_total, "row_cap": phase.row_cap,
    }  # fmt: skip


def list_phases(
    session: Session, config: ServerConfig, *, now: datetime.datetime | None = None
) -> list[dict[str, Any]]:
    """:func:`phase_view` of every phase, in config order."""
    return [phase_view(session, config, p, now=now) for p in config.phases]


def reveal_phase(session: Session, config: ServerConfig, phase: PhaseConfig | str) -> None:
    """Reveal a blind phase's scores to everyone (idempotent: the first reveal time is kept)."""
    phase = _phase(config, phase)
    with write_transaction(session):
        state = _state(session, phase)
        if state is None:
            session.add(PhaseState(phase=phase.name, revealed_at=utcnow(), frozen=False))
        elif state.revealed_at is None:
            state.revealed_at = utcnow()
    log.info("phase %r revealed", phase.name)


def freeze_phase(session: Session, config: ServerConfig, phase: PhaseConfig | str, frozen: bool = True) -> None:
    """Stop (or resume) accepting submissions to a phase before its end."""
    phase = _phase(config, phase)
    with write_transaction(session):
        state = _state(session, phase)
        if state is None:
            session.add(PhaseState(phase=phase.name, revealed_at=None, frozen=frozen))
        else:
            state.frozen = frozen


# ----------------------------------------------------------------------------- quotas
def _next_midnight(now: datetime.datetime) -> datetime.datetime:
    day = datetime.datetime(now.year, now.month, now.day, tzinfo=datetime.UTC)
    return day + datetime.timedelta(days=1)


def _counted(
    session: Session,
    team_id: int,
    phase: str,
    since: datetime.datetime | None = None,
    until: datetime.datetime | None = None,
) -> int:
    q = select(func.count(Submission.id)).where(
        Submission.team_id == team_id,
        Submission.phase == phase,
        Submission.is_baseline.is_(False),
        Submission.status.not_in(("failed", "cancelled")),
    )
    if since is not None:
        q = q.where(Submission.created_at >= since)
    if until is not None:
        q = q.where(Submission.created_at < until)
    return int(session.scalar(q) or 0)


def quota_status(
    session: Session,
    config: ServerConfig,
    team: Team,
    phase: PhaseConfig | str,
    *,
    now: datetime.datetime | None = None,
) -> dict[str, Any]:
    """The team's submission quota in a phase.

    Returns
    -------
    dict
        ``used_today``, ``max_per_day``, ``used_total``, ``max_total``, ``remaining_today``
        (what may still be submitted today: the smaller of the day's and the total's rest) and
        ``resets_at`` (ISO time of the next UTC midnight, or None when the total is used up).
    """
    phase, now = _phase(config, phase), _now(now)
    resets = _next_midnight(now)
    used_today = _counted(session, team.id, phase.name, resets - datetime.timedelta(days=1), resets)
    used_total = _counted(session, team.id, phase.name)
    remaining = max(0, min(phase.max_per_day - used_today, phase.max_total - used_total))
    total_left = phase.max_total - used_total > 0
    return {
        "used_today": used_today, "max_per_day": phase.max_per_day, "used_total": used_total,
        "max_total": phase.max_total, "remaining_today": remaining, "resets_at": _iso(resets) if total_left else None,
    }  # fmt: skip


def _check_quota(
    session: Session, config: ServerConfig, team: Team, phase: PhaseConfig, now: datetime.datetime
) -> None:
    quota = quota_status(session, config, team, phase, now=now)
    if quota["remaining_today"] > 0:
        return
    if quota["used_total"] >= phase.max_total:
        raise QuotaExceeded(f"team {team.name!r} used all {phase.max_total} submissions of phase {phase.name!r}",
                            reset_at=None, remaining=quota)  # fmt: skip
    reset = _next_midnight(now)
    message = (f"team {team.name!r} used its {phase.max_per_day} submissions of today (UTC) in phase "
               f"{phase.name!r}; the next one is possible at {_iso(reset)}")  # fmt: skip
    raise QuotaExceeded(message, reset_at=reset, remaining=quota)


def _check_open(session: Session, phase: PhaseConfig, now: datetime.datetime) -> None:
    if now < phase.start:
        raise PhaseClosed(f"phase {phase.name!r} opens at {_iso(phase.start)}")
    if now >= phase.end:
        raise PhaseClosed(f"phase {phase.name!r} closed at {_iso(phase.end)}")
    state = _state(session, phase)
    if state is not None and state.frozen:
        raise PhaseClosed(f"phase {phase.name!r} is frozen by the host: no submissions are accepted")


# ----------------------------------------------------------------------------- submissions
#: Longest ``method`` and URL shown on the site (characters, after cleaning).
METHOD_MAX_CHARS, URL_MAX_CHARS = 200, 500
#: Bidirectional controls (embeddings, overrides, isolates, marks) and C0/C1 control characters:
#: removed from participant text, so a name cannot reorder what the leaderboard shows around it.
_UNSHOWN = re.compile("[\u202a-\u202e\u2066-\u2069\u200e\u200f\u061c\x00-\x1f\x7f-\x9f]")


def clean_text(value: Any) -> Any:
    """A participant's metadata string without bidirectional or control characters, stripped (None if empty);
    anything that is not a string is returned as is (and refused by the checks)."""
    if not isinstance(value, str):
        return value
    return _UNSHOWN.sub("", value).strip() or None


def _metadata_problems(
    method: Any, paper_url: Any, code_url: Any, *, where: str = "metadata"
) -> list[dict[str, Any]]:
    out = []
    if method is not None and (not isinstance(method, str) or len(method) > METHOD_MAX_CHARS):
        size = f" (got {len(method):,})" if isinstance(method, str) else ""
        out.append({"file": where, "row": None,
                    "message": f"method must be a string of at most {METHOD_MAX_CHARS} characters{size}"})  # fmt: skip
    for key, value in (("paper_url", paper_url), ("code_url", code_url)):
        if value is None:
            continue
        if not isinstance(value, str) or len(value) > URL_MAX_CHARS or not value.startswith(("http://", "https://")):
            out.append({"file": where, "row": None, "message": f"{key} must be an http(s) URL of at most "
                        f"{URL_MAX_CHARS} characters"})  # fmt: skip
    return out


def _receive(store: ArtefactStore, upload: Any, limit: int) -> PendingUpload:
    """Any accepted upload form → a pending upload in the store's tmp folder (nothing stored yet)."""
    if isinstance(upload, PendingUpload):
        upload.finish()
        return upload
    if isinstance(upload, (str, os.PathLike)):
        path = Path(upload)
        if path.is_dir():
            store.tmp.mkdir(parents=True, exist_ok=True)
            zipped = store.tmp / f"folder-{uuid.uuid4().hex}.zip"
            try:
                zip_folder(path, zipped)
                return store.receive(iter_file(zipped), limit)
            finally:
                zipped.unlink(missing_ok=True)
        if not path.is_file():
            raise Invalid("no upload", [{"file": _UPLOAD_NAME, "row": None, "message": "no such file"}])
        return store.receive(iter_file(path), limit)
    if hasattr(upload, "read"):
        stream: BinaryIO = upload
        return store.receive(iter(lambda: stream.read(2**20), b""), limit)
    if isinstance(upload, (bytes, bytearray)):
        return store.receive([bytes(upload)], limit)
    return store.receive(upload, limit)


#: Problems listed one by one per distinct message (the rest counted), and in all (the rest counted).
PROBLEMS_PER_MESSAGE, PROBLEMS_LISTED = 10, 200


def cap_problems(problems: list[dict[str, Any]], *, per_message: int = PROBLEMS_PER_MESSAGE,
                 total: int = PROBLEMS_LISTED) -> list[dict[str, Any]]:  # fmt: skip
    """A long problem list made short, as missing views are: the first ``per_message`` problems of
    each distinct message, then one problem counting the rest of that message (with the files'
    names cut); at most ``total`` in all, then one counting what is left. The order is kept."""
    seen: dict[str, int] = {}
    kept: list[dict[str, Any]] = []
    for p in problems:
        n = seen[p["message"]] = seen.get(p["message"], 0) + 1
        if n <= per_message:
            kept.append(p)
    for message, n in seen.items():
        if n > per_message:
            kept.append({"file": _UPLOAD_NAME, "row": None, "message": f"{n - per_message:,} more files with the "
                         f"problem {message!r} (the first {per_message} are listed)"})  # fmt: skip
    if len(kept) > total:
        rest = len(kept) - total
        kept = [*kept[:total], {"file": _UPLOAD_NAME, "row": None,
                                "message": f"{rest:,} more problems (the first {total} are listed)"}]  # fmt: skip
    return kept


def _clean(text: str, path: Path) -> str:
    """Server paths never reach the participant: the upload is called upload.zip in messages."""
    return text.replace(str(path), _UPLOAD_NAME).replace(path.name, _UPLOAD_NAME)


def _validate_upload(
    config: ServerConfig, phase: PhaseConfig, path: Path
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Problems (JSON-able dicts) of an uploaded zip for ``phase``, and its ``submission.json``."""
    from benchmark.score import scored_views
    from benchmark.submission import LIMITS, Problem, validate
    from benchmark.submission import Submission as SubmissionReader
    from graspnet_planar.sources.graspnet import GraspNetDataset

    def as_dict(p: Problem) -> dict[str, Any]:
        return {"file": _clean(p.file, path), "row": p.row, "message": _clean(p.message, path)}

    limits = dataclasses.replace(LIMITS, row_cap=phase.row_cap)
    try:
        reader = SubmissionReader.open(path, limits=limits)
    except SubmissionError as exc:
        return [{"file": _UPLOAD_NAME, "row": None, "message": _clean(str(exc), path)}], {}
    with reader:
        meta = dict(reader.meta)
        camera = meta.get("camera")
        if camera not in phase.cameras:
            problems = [as_dict(p) for p in reader.problems]
            if isinstance(camera, str) and not any(p["file"] == "submission.json" and "camera" in p["message"]
                                                   for p in problems):  # fmt: skip
                problems.append({"file": "submission.json", "row": None, "message": f'"camera" is {camera!r}; '
                                 f"phase {phase.name!r} accepts {', '.join(phase.cameras)}"})  # fmt: skip
            return problems or [{"file": "submission.json", "row": None, "message": 'missing "camera"'}], meta
        dataset = GraspNetDataset(config.ground_truth)
        protocol = phase.protocol_object
        views = {scene: scored_views(dataset, scene, camera, protocol) for scene in phase.scenes}
        report = validate(reader, dataset=dataset, scenes=list(phase.scenes), camera=camera, views=views,
                          protocol=protocol)  # fmt: skip
        return [as_dict(p) for p in report], meta


def accept_submission(
    session: Session,
    config: ServerConfig,
    store: ArtefactStore,
    team: Team,
    phase_name: str,
    upload_path_or_stream: Any,
    *,
    method: str | None = None,
    paper_url: str | None = None,
    code_url: str | None = None,
    extra_data: bool = False,
    is_baseline: bool = False,
    now: datetime.datetime | None = None,
) -> Submission:
    """Check, store and queue an upload.

    In order: the phase exists (NotFound) and is open (PhaseClosed; baselines may be added any
    time); a quick quota pre-check (QuotaExceeded, before any upload work); the upload is
    received under the size cap (TooLarge); the evaluator's :func:`~benchmark.submission.validate`
    runs against the phase's ground truth, scenes, scored views, protocol and row cap, with the
    camera that ``submission.json`` declares (one of the phase's) → Invalid with every problem;
    then, in ONE transaction, the atomic quota check, the submission row, its job, and the move of
    the artefact into the store. Nothing is left behind on any error.

    Parameters
    ----------
    upload_path_or_stream
        A path to a zip (or a folder, zipped here), a :class:`~benchmark.server.storage.PendingUpload`,
        an iterable of ``bytes`` chunks, ``bytes``, or a binary file object.
    method, paper_url, code_url, extra_data
        Metadata; when None/False, the values of ``submission.json`` are used.
    is_baseline
        A host baseline: pinned on the leaderboard, no quota, no window (Forbidden for non-host teams).

    Returns
    -------
    Submission
        The new row (status ``queued``).
    """
    now, phase = _now(now), phase_or_404(config, phase_name)
    if is_baseline and not team.privileged:
        raise Forbidden("only the host can add baselines")
    method, paper_url, code_url = clean_text(method), clean_text(paper_url), clean_text(code_url)
    if problems := _metadata_problems(method, paper_url, code_url):
        raise Invalid("bad submission metadata", problems)
    if not is_baseline:
        _check_open(session, phase, now)
        _check_quota(session, config, team, phase, now)  # early answer; checked again atomically below
    end_autobegun(session)  # no read snapshot held open during the upload and validation
    pending = _receive(store, upload_path_or_stream, config.upload_limit_bytes)
    try:
        problems, meta = _validate_upload(config, phase, pending.path)
        if not problems:  # submission.json's own metadata obeys the same limits as the form's
            meta = {**meta, **{k: clean_text(meta.get(k)) for k in ("method", "paper_url", "code_url")}}
            problems = _metadata_problems(None if method else meta["method"], None if paper_url else meta["paper_url"],
                                          None if code_url else meta["code_url"], where="submission.json")  # fmt: skip
        if problems:
            raise Invalid(f"the submission has {len(problems):,} problem{'s' * (len(problems) != 1)}; "
                          "nothing was queued", cap_problems(problems))  # fmt: skip
        with write_transaction(session):
            if not is_baseline:
                if _is_pg(session):  # serialise this team's submissions (SQLite: BEGIN IMMEDIATE did)
                    session.execute(select(Team.id).where(Team.id == team.id).with_for_update())
                _check_quota(session, config, team, phase, now)
            sub = Submission(
                public_id=uuid.uuid4().hex, team_id=team.id, phase=phase.name, camera=meta["camera"],
                format=meta.get("format"), sha256=pending.sha256, size_bytes=pending.size,
                artefact=store.relative(pending.sha256), method=method or meta.get("method"),
                paper_url=paper_url or meta.get("paper_url"), code_url=code_url or meta.get("code_url"),
                extra_data=bool(extra_data or meta.get("extra_data", False)), is_baseline=is_baseline,
                status="queued", created_at=now,
            )  # fmt: skip
            session.add(sub)
            session.flush()
            job = Job(submission_id=sub.id, evaluator_version=config.evaluator_version, status="queued", attempts=0,
                      max_attempts=config.queue.max_attempts, priority=0, created_at=now)  # fmt: skip
            session.add(job)
            session.flush()
            pending.commit()  # the artefact appears only with its row (a failed commit leaves a harmless duplicate)
    finally:
        pending.discard()  # a no-op once committed
    log.info("submission %s of team %r to phase %r (%s, %d bytes) queued", sub.public_id, team.name, phase.name,
             sub.camera, sub.size_bytes)  # fmt: skip
    return sub


def get_submission(session: Session, team: Team | None, public_id: str) -> Submission:
    """A submission by public id, if ``team`` may see it (its own; any for the host).

    Raises
    ------
    NotFound
        No such id, a malformed one, or another team's submission (indistinguishable on purpose).
    """
    if not isinstance(public_id, str) or not PUBLIC_ID_PATTERN.match(public_id):
        raise NotFound("no such submission")
    sub = session.scalar(select(Submission).where(Submission.public_id == public_id))
    if sub is None or team is None or (sub.team_id != team.id and not team.privileged):
        raise NotFound("no such submission")
    return sub


def list_submissions(session: Session, team: Team, phase: str | None = None) -> list[Submission]:
    """The team's submissions (newest first), optionally of one phase."""
    q = select(Submission).where(Submission.team_id == team.id)
    if phase is not None:
        q = q.where(Submission.phase == phase)
    return list(session.scalars(q.order_by(Submission.created_at.desc(), Submission.id.desc())))


def _latest_job(session: Session, submission_id: int) -> Job | None:
    return session.scalar(select(Job).where(Job.submission_id == submission_id).order_by(Job.id.desc()).limit(1))


def _queue_position(session: Session, job: Job) -> int:
    ahead = session.scalar(
        select(func.count(Job.id)).where(
            Job.status == "queued",
            Job.evaluator_version == job.evaluator_version,
            (Job.priority > job.priority) | ((Job.priority == job.priority) & (Job.id < job.id)),
        )
    )
    return int(ahead or 0) + 1


def _result(session: Session, submission_id: int, version: str) -> Result | None:
    return session.scalar(
        select(Result).where(Result.submission_id == submission_id, Result.evaluator_version == version)
    )


def submission_view(session: Session, config: ServerConfig, sub: Submission, *, viewer: Team | None) -> dict[str, Any]:
    """The JSON-able status of a submission as ``viewer`` may see it.

    Keys: ``id``, ``team``, ``status``, ``phase``, ``camera``, ``format``, ``method``, ``paper_url``,
    ``code_url``, ``extra_data``, ``baseline``, ``sha256``, ``size_bytes``, ``created_at``,
    ``started_at``, ``finished_at``, ``queue_position`` (1-based among the queued jobs of its
    evaluator version; None unless queued), ``attempts``, ``max_attempts``, ``public_error``,
    ``problems``, ``evaluator_version``, ``scores`` (flat metrics at the configured evaluator
    version, percent; None while unscored or hidden), ``warnings`` (the report's validation warnings:
    implausible rows scored as graspnetAPI scores them, ``count`` and ``first``; None while unscored or
    hidden), ``scores_hidden``, ``phase_retired`` (the
    phase is no longer in the config: still listed, scores shown to the host only); for the host also
    ``host_log`` and ``results`` (every evaluator version's metrics).
    """
    phase = configured_phase(config, sub.phase)
    job = _latest_job(session, sub.id)
    # a retired phase's visibility is unknown now (it may have been blind): only the host sees its scores
    privileged = viewer is not None and viewer.privileged
    visible = privileged if phase is None else scores_visible(session, phase, viewer)
    result = _result(session, sub.id, config.evaluator_version)
    team = session.get(Team, sub.team_id)
    view = {
        "id": sub.public_id, "team": team.name if team else None, "status": sub.status, "phase": sub.phase,
        "camera": sub.camera, "format": sub.format, "method": clean_text(sub.method), "paper_url": sub.paper_url,
        "code_url": sub.code_url, "extra_data": sub.extra_data, "baseline": sub.is_baseline, "sha256": sub.sha256,
        "size_bytes": sub.size_bytes, "created_at": _iso(sub.created_at), "started_at": _iso(sub.started_at),
        "finished_at": _iso(sub.finished_at),
        "queue_position": _queue_position(session, job) if job is not None and job.status == "queued" else None,
        "attempts": job.attempts if job else 0, "max_attempts": job.max_attempts if job else 0,
        "public_error": sub.public_error, "problems": sub.problems or [],
        "evaluator_version": config.evaluator_version,
        "scores": dict(result.metrics) if result is not None and visible else None,
        "scores_comparable": (None if result is None or phase is None else
                              comparable(phase, result.report.get("scenes"), result.report.get("protocol"))),
        "scores_hidden": not visible, "phase_retired": phase is None,
        "warnings": (result.report.get("warnings") or {"count": 0, "first": []}) if result is not None and visible
                    else None,
    }  # fmt: skip
    if viewer is not None and viewer.privileged:
        jobs = session.scalars(select(Job).where(Job.submission_id == sub.id).order_by(Job.id))
        view["host_log"] = "\n".join(j.host_log for j in jobs if j.host_log) or None
        results = session.scalars(select(Result).where(Result.submission_id == sub.id).order_by(Result.id))
        view["results"] = [{"evaluator_version": r.evaluator_version, "created_at": _iso(r.created_at),
                            "metrics": dict(r.metrics)} for r in results]  # fmt: skip
    return view


def submission_report(
    session: Session, config: ServerConfig, sub: Submission, *, viewer: Team | None
) -> dict[str, Any]:
    """The full report JSON of a scored submission (configured evaluator version).

    Raises
    ------
    NotFound
        Not scored at this version yet, or its scores are hidden from ``viewer`` (blind phase).
    """
    phase = configured_phase(config, sub.phase)
    if phase is None and not (viewer is not None and viewer.privileged):
        raise NotFound(f"no report (phase {sub.phase!r} was retired by the host)")
    if phase is not None and not scores_visible(session, phase, viewer):
        raise NotFound("no report (scores of this phase are hidden until the host reveals them)")
    result = _result(session, sub.id, config.evaluator_version)
    if result is None:
        raise NotFound("no report yet")
    return dict(result.report)


def cancel_submission(session: Session, team: Team, public_id: str) -> Submission:
    """Cancel a queued or running submission of ``team`` (its jobs stop: a worker loses the lease).

    Raises
    ------
    NotFound
        Not the team's (see :func:`get_submission`).
    Conflict
        Already finished, failed or cancelled.
    """
    sub = get_submission(session, team, public_id)
    now = utcnow()
    with write_transaction(session):
        # lock order job → submission, as the worker side takes them (no deadlock on PostgreSQL)
        session.execute(_locked(session, select(Job.id).where(Job.submission_id == sub.id))).all()
        q = select(Submission).where(Submission.id == sub.id).execution_options(populate_existing=True)
        sub = session.scalars(_locked(session, q)).one()
        if sub.status not in ("queued", "running"):
            raise Conflict(f"submission {public_id} is {sub.status}; only queued or running ones can be cancelled")
        session.execute(update(Job).where(Job.submission_id == sub.id, Job.status.in_(("queued", "running")))
                        .values(status="cancelled", finished_at=now, lease=None))  # fmt: skip
        sub.status, sub.finished_at = "cancelled", now
    log.info("submission %s cancelled by team %r", public_id, team.name)
    return sub


def me_view(
    session: Session, config: ServerConfig, team: Team, *, now: datetime.datetime | None = None
) -> dict[str, Any]:
    """The team, its flags and its quota in every phase."""
    return {
        "team": team.name, "is_admin": team.is_admin, "is_host": team.is_host,
        "quotas": {p.name: quota_status(session, config, team, p, now=now) for p in config.phases},
    }  # fmt: skip


# ----------------------------------------------------------------------------- leaderboards
def metrics_from_report(report: dict[str, Any]) -> dict[str, float]:
    """Flat, percent metrics of a report: ``{"all/AP": 55.2, "all/AP0.8": ..., "test_seen/AP": ...}``."""
    results = report.get("results", {})
    out = {f"all/{m}": 100.0 * float(results[m]) for m in _METRICS if m in results}
    for split, values in results.get("by_split", {}).items():
        out.update({f"{split}/{m}": 100.0 * float(values[m]) for m in _METRICS if m in values})
    return out


def comparable(phase: PhaseConfig, scenes: Any, protocol: Any) -> bool:
    """Whether a result computed over ``scenes`` with ``protocol`` (a report's ``"scenes"`` and
    ``"protocol"``) may be ranked with the phase's current results: the same scene set and the same
    protocol parameters. A report without those keys (not written by the scorer) is not judged."""
    if scenes is not None:
        try:
            if sorted(int(s) for s in scenes) != list(phase.scenes):
                return False
        except (TypeError, ValueError):
            return False
    if protocol is not None:
        want = json.dumps(phase.protocol_object.to_dict(), sort_keys=True)
        if json.dumps(protocol, sort_keys=True) != want:
            return False
    return True


def leaderboard_columns(phase: PhaseConfig) -> list[dict[str, str]]:
    """The score columns of a phase: overall AP, AP0.8, AP0.4, then per GraspNet split the phase covers."""
    splits = ["all"] + [s for s in _SPLIT_ORDER if any(scene in SPLITS[s] for scene in phase.scenes)]
    return [{"key": f"{s}/{m}", "split": s, "metric": m, "title": f"{_SPLIT_TITLES[s]} {m}"}
            for s in splits for m in _METRICS]  # fmt: skip


def leaderboard(
    session: Session,
    config: ServerConfig,
    phase_name: str,
    camera: str,
    *,
    viewer: Team | None = None,
    now: datetime.datetime | None = None,
) -> dict[str, Any]:
    """A phase's leaderboard for one camera (rules in the module docstring).

    Returns
    -------
    dict
        ``phase``, ``camera``, ``protocol``, ``evaluator_version``, ``generated_at``, ``columns``
        (``key``, ``split``, ``metric``, ``title``), ``hidden`` (blind and unrevealed),
        ``not_comparable`` (results left out: computed over another scene set or protocol than the
        phase's current ones, see :func:`comparable`) and ``rows``
        (``rank`` — None for baselines —, ``team``, ``method``, ``paper_url``, ``code_url``,
        ``extra_data``, ``baseline``, ``submitted_at``, ``submission_id``, ``scores``); no rows
        for non-hosts while hidden.

    Raises
    ------
    NotFound
        No such phase, or the phase has no such camera.
    """
    phase = phase_or_404(config, phase_name)
    if camera not in phase.cameras:
        raise NotFound(f"phase {phase.name!r} has no camera {camera!r} (cameras: {', '.join(phase.cameras)})")
    visible = scores_visible(session, phase, viewer)
    state = _state(session, phase)
    hidden = phase.blind and not (state is not None and state.revealed_at is not None)
    board: dict[str, Any] = {
        "phase": phase.name, "camera": camera, "protocol": phase.protocol,
        "evaluator_version": config.evaluator_version, "generated_at": _iso(_now(now)),
        "columns": leaderboard_columns(phase), "hidden": hidden, "rows": [],
    }  # fmt: skip
    if not visible:
        return board
    found = session.execute(
        select(Submission, Result.metrics, Result.report["scenes"], Result.report["protocol"], Team.name,
               Team.is_host, Team.is_admin)
        .join(Result, (Result.submission_id == Submission.id) & (Result.evaluator_version == config.evaluator_version))
        .join(Team, Team.id == Submission.team_id)
        .where(Submission.phase == phase.name, Submission.camera == camera,
               Submission.status.not_in(("failed", "cancelled")))
    ).all()  # fmt: skip

    def order(entry: tuple[Submission, dict[str, float]]) -> tuple[float, datetime.datetime, int]:
        sub, metrics = entry
        return (-float(metrics.get(_PRIMARY, float("-inf"))), sub.created_at, sub.id)

    best: dict[int, tuple[Submission, dict[str, float]]] = {}
    baselines, names = [], {}
    board["not_comparable"] = 0
    for sub, metrics, scenes, protocol, name, is_host, is_admin in found:
        if not comparable(phase, scenes, protocol):  # scored over other scenes or another protocol: never ranked
            board["not_comparable"] += 1
            continue
        names[sub.team_id] = name
        if sub.is_baseline:
            baselines.append((sub, metrics))
        elif not (is_host or is_admin):
            if sub.team_id not in best or order((sub, metrics)) < order(best[sub.team_id]):
                best[sub.team_id] = (sub, metrics)
    entries = sorted([*best.values(), *baselines], key=order)
    rank = 0
    for sub, metrics in entries:
        if not sub.is_baseline:
            rank += 1
        board["rows"].append({
            "rank": None if sub.is_baseline else rank, "team": names[sub.team_id], "method": clean_text(sub.method),
            "paper_url": sub.paper_url, "code_url": sub.code_url, "extra_data": sub.extra_data,
            "baseline": sub.is_baseline, "submitted_at": _iso(sub.created_at), "submission_id": sub.public_id,
            "scores": {c["key"]: metrics.get(c["key"]) for c in board["columns"]},
        })  # fmt: skip
    return board


def leaderboard_csv(board: dict[str, Any]) -> str:
    """A :func:`leaderboard` as CSV (one header row; scores in percent with 2 decimals; empty = none)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    keys = [c["key"] for c in board["columns"]]
    writer.writerow(["rank", "team", "method", "baseline", "extra_data", "submitted_at", "paper_url", "code_url",
                     *keys])  # fmt: skip
    for row in board["rows"]:
        scores = [("" if row["scores"].get(k) is None else f"{row['scores'][k]:.2f}") for k in keys]
        cells = [row["rank"] or "", row["team"], row["method"] or "", row["baseline"], row["extra_data"],
                 row["submitted_at"], row["paper_url"] or "", row["code_url"] or "", *scores]  # fmt: skip
        writer.writerow([_csv_safe(str(c)) for c in cells])
    return out.getvalue()


def _csv_safe(cell: str) -> str:
    """Defuse spreadsheet formulas in participant-chosen text (CSV injection)."""
    return "'" + cell if cell[:1] in ("=", "+", "-", "@", "\t", "\r") and not _is_number(cell) else cell


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# ----------------------------------------------------------------------------- status page
def status(
    session: Session, config: ServerConfig, now: datetime.datetime | None = None, *, host: bool = True
) -> dict[str, Any]:
    """Queue and worker health (no team names, no scores).

    ``host=False`` (what the public ``/status`` and ``/api/v1/status`` get) keeps counts and
    heartbeat ages only: ``running`` loses the job and worker ids, ``workers`` become
    ``{state, alive, busy, heartbeat_age_s, jobs_done}`` without id, host name, PID, evaluator
    version or job, and ``worker_counts`` (``total``, ``alive``, ``busy``) is added for both.

    Returns
    -------
    dict
        ``now``, ``evaluator_version``, ``queue`` (``length``, ``by_phase``, ``by_version``,
        ``oldest_queued_age_s``), ``running`` (job, phase, camera, worker, attempts, started, heartbeat
        age) and ``workers`` (id, hostname, pid, evaluator version, started, last heartbeat and its age,
        ``alive``: a heartbeat within the job timeout and not stopped, current job, jobs done).
    """
    now = _now(now)
    queued = session.execute(
        select(Submission.phase, Job.evaluator_version, func.count(Job.id), func.min(Job.created_at))
        .join(Submission, Submission.id == Job.submission_id)
        .where(Job.status == "queued")
        .group_by(Submission.phase, Job.evaluator_version)
    ).all()
    by_phase: dict[str, int] = {}
    by_version: dict[str, int] = {}
    oldest = None
    for phase, version, n, first in queued:
        by_phase[phase] = by_phase.get(phase, 0) + int(n)
        by_version[version] = by_version.get(version, 0) + int(n)
        oldest = first if oldest is None or first < oldest else oldest
    running = session.execute(
        select(Job, Submission.phase, Submission.camera)
        .join(Submission, Submission.id == Job.submission_id)
        .where(Job.status == "running")
        .order_by(Job.id)
    ).all()
    workers = session.scalars(select(Worker).order_by(Worker.started_at.desc())).all()
    timeout = config.queue.job_timeout_s

    def age(t: datetime.datetime | None) -> float | None:
        return None if t is None else round((now - t).total_seconds(), 1)

    full: dict[str, Any] = {
        "now": _iso(now),
        "evaluator_version": config.evaluator_version,
        "queue": {"length": sum(by_phase.values()), "by_phase": by_phase, "by_version": by_version,
                  "oldest_queued_age_s": age(oldest)},
        "running": [{"job": j.id, "phase": phase, "camera": camera, "worker": j.worker_id, "attempts": j.attempts,
                     "started_at": _iso(j.claimed_at), "heartbeat_age_s": age(j.heartbeat_at)}
                    for j, phase, camera in running],
        "workers": [{"id": w.id, "hostname": w.hostname, "pid": w.pid, "evaluator_version": w.evaluator_version,
                     "started_at": _iso(w.started_at), "heartbeat_at": _iso(w.heartbeat_at),
                     "heartbeat_age_s": age(w.heartbeat_at), "stopped_at": _iso(w.stopped_at),
                     "alive": w.stopped_at is None and (now - w.heartbeat_at).total_seconds() < timeout,
                     "current_job": w.current_job_id, "jobs_done": w.jobs_done} for w in workers],
    }  # fmt: skip
    for w in full["workers"]:
        w["state"] = ("stopped" if w["stopped_at"] else "not responding" if not w["alive"] else
                      "scoring" if w["current_job"] else "idle")  # fmt: skip
    full["worker_counts"] = {"total": len(workers), "alive": sum(w["alive"] for w in full["workers"]),
                             "busy": sum(bool(w["alive"] and w["current_job"]) for w in full["workers"])}  # fmt: skip
    if host:
        return full
    public_running = ("phase", "camera", "attempts", "started_at", "heartbeat_age_s")
    public_worker = ("state", "alive", "heartbeat_age_s", "jobs_done")
    return {
        **full,
        "running": [{k: r[k] for k in public_running} for r in full["running"]],
        "workers": [{**{k: w[k] for k in public_worker}, "busy": bool(w["alive"] and w["current_job"])}
                    for w in full["workers"]],
    }  # fmt: skip


# ----------------------------------------------------------------------------- queue (worker side)
@dataclass(frozen=True)
class ClaimedJob:
    """A job a worker holds: everything it needs to score, and the lease that proves ownership."""

    job_id: int
    lease: str
    submission_id: int
    public_id: str
    phase: str
    camera: str
    artefact: Path
    attempts: int
    max_attempts: int
    evaluator_version: str


def _sync_submission(session: Session, submission_id: int, now: datetime.datetime) -> None:
    """A submission's status follows its latest job."""
    sub = session.get(Submission, submission_id)
    job = _latest_job(session, submission_id)
    if sub is None or job is None:
        return
    status = {"queued": "queued", "running": "running", "done": "finished", "failed": "failed",
              "cancelled": "cancelled"}[job.status]  # fmt: skip
    sub.status = status
    if status == "running":
        sub.started_at, sub.finished_at = job.claimed_at, None
    elif status in ("finished", "failed", "cancelled"):
        sub.finished_at = job.finished_at or now
    else:
        sub.finished_at = None
    sub.public_error = None if status == "finished" else job.public_error


def _locked(session: Session, q: Any, *, skip_locked: bool = False) -> Any:
    return q.with_for_update(skip_locked=skip_locked) if _is_pg(session) else q


def claim_job(
    session_factory: sessionmaker[Session],
    worker_id: str,
    config: ServerConfig,
    *,
    now: datetime.datetime | None = None,
) -> ClaimedJob | None:
    """Claim the next queued job of ``config.evaluator_version`` (highest priority, then oldest).

    Exclusive: PostgreSQL ``SELECT ... FOR UPDATE SKIP LOCKED`` (concurrent workers take different
    rows), SQLite ``BEGIN IMMEDIATE`` (claims are serialised). The job becomes ``running`` under a
    fresh lease, its attempt count goes up, and its submission becomes ``running``.
    """
    now = _now(now)
    store = ArtefactStore(config.artefacts)
    with session_factory() as session, write_transaction(session):
        configured = select(Submission.id).where(Submission.phase.in_([p.name for p in config.phases]))
        q = (
            select(Job)
            .where(Job.status == "queued", Job.evaluator_version == config.evaluator_version,
                   Job.submission_id.in_(configured))  # never a retired phase's job; only the job row is locked
            .order_by(Job.priority.desc(), Job.id)
            .limit(1)
        )  # fmt: skip
        job = session.scalar(_locked(session, q, skip_locked=True))
        if job is None:
            return None
        sub = session.get(Submission, job.submission_id)
        assert sub is not None  # a foreign key
        job.status, job.attempts, job.lease, job.worker_id = "running", job.attempts + 1, uuid.uuid4().hex, worker_id
        job.claimed_at = job.heartbeat_at = now
        session.execute(update(Worker).where(Worker.id == worker_id).values(current_job_id=job.id, heartbeat_at=now))
        session.flush()
        _sync_submission(session, sub.id, now)
        claimed = ClaimedJob(
            job_id=job.id, lease=job.lease, submission_id=sub.id, public_id=sub.public_id, phase=sub.phase,
            camera=sub.camera, artefact=store.root / sub.artefact, attempts=job.attempts,
            max_attempts=job.max_attempts, evaluator_version=job.evaluator_version,
        )  # fmt: skip
    log.info("worker %s claimed job %d (submission %s, attempt %d of %d)", worker_id, claimed.job_id,
             claimed.public_id, claimed.attempts, claimed.max_attempts)  # fmt: skip
    return claimed


def _leased_job(session: Session, job_id: int, lease: str) -> Job | None:
    q = select(Job).where(Job.id == job_id, Job.lease == lease, Job.status == "running")
    return session.scalar(_locked(session, q))


def heartbeat(
    session_factory: sessionmaker[Session], job_id: int, lease: str, *, now: datetime.datetime | None = None
) -> bool:
    """Renew a job's lease; False when it was lost (requeued, cancelled, or taken over)."""
    now = _now(now)
    with session_factory() as session, write_transaction(session):
        n = session.execute(
            update(Job).where(Job.id == job_id, Job.lease == lease, Job.status == "running").values(heartbeat_at=now)
        ).rowcount  # type: ignore[attr-defined]
    return n == 1


def _append_log(job: Job, text: str, now: datetime.datetime) -> None:
    entry = f"--- attempt {job.attempts} of {job.max_attempts}, worker {job.worker_id}, {_iso(now)}\n{text.rstrip()}\n"
    log_text = (job.host_log or "") + entry
    job.host_log = log_text[-_HOST_LOG_LIMIT:]


def complete_job(
    session_factory: sessionmaker[Session],
    job_id: int,
    lease: str,
    report: dict[str, Any],
    *,
    now: datetime.datetime | None = None,
) -> bool:
    """Record a finished scoring: the job is done and the result row written, in one transaction.

    Idempotent: the result is keyed by (submission, evaluator version); an existing row is kept.
    Fenced: nothing is written unless ``lease`` still holds the running job (returns False).
    """
    now = _now(now)
    metrics = metrics_from_report(report)
    with session_factory() as session, write_transaction(session):
        job = _leased_job(session, job_id, lease)
        if job is None:
            log.warning("job %d: lease %s no longer holds it; its result is dropped", job_id, lease[:8])
            return False
        job.status, job.finished_at, job.public_error = "done", now, None
        if _result(session, job.submission_id, job.evaluator_version) is None:
            try:
                with session.begin_nested():
                    session.add(Result(submission_id=job.submission_id, evaluator_version=job.evaluator_version,
                                       metrics=metrics, report=report, created_at=now))  # fmt: skip
            except IntegrityError:  # written meanwhile by another job of the same key: keep that one
                log.info("job %d: result for (%d, %s) exists; kept", job_id, job.submission_id, job.evaluator_version)
        if job.worker_id is not None:
            session.execute(update(Worker).where(Worker.id == job.worker_id)
                            .values(jobs_done=Worker.jobs_done + 1, current_job_id=None, heartbeat_at=now))  # fmt: skip
        session.flush()
        _sync_submission(session, job.submission_id, now)
    log.info("job %d done", job_id)
    return True


def fail_job(
    session_factory: sessionmaker[Session],
    job_id: int,
    lease: str,
    *,
    public_error: str,
    host_log: str,
    retryable: bool,
    problems: list[dict[str, Any]] | None = None,
    now: datetime.datetime | None = None,
    config: ServerConfig | None = None,
) -> bool:
    """Record a failed attempt: requeued when ``retryable`` and attempts remain, else failed for good.

    A retryable failure that used the last attempt (the scorer's fault, not the submission's) is
    reported to the host through ``config.notify`` (:func:`notify_failure`) once committed.

    ``public_error`` (and ``problems``) are shown to the participant; ``host_log`` (tracebacks) is
    appended to the job's host-only log. Fenced like :func:`complete_job`; returns False when the
    lease was lost.
    """
    now = _now(now)
    with session_factory() as session, write_transaction(session):
        job = _leased_job(session, job_id, lease)
        if job is None:
            log.warning("job %d: lease %s no longer holds it; its failure is dropped", job_id, lease[:8])
            return False
        _append_log(job, host_log, now)
        again = retryable and job.attempts < job.max_attempts
        job.public_error = public_error
        if again:
            job.status, job.lease, job.worker_id = "queued", None, None
        else:
            job.status, job.finished_at = "failed", now
        event = _failure_event(session, job, now) if retryable and not again else None
        if problems is not None:
            sub = session.get(Submission, job.submission_id)
            if sub is not None:
                sub.problems = cap_problems(problems)
        _detach_job(session, job, now)
    log.info("job %d attempt failed (%s)", job_id, "requeued" if again else "failed for good")
    if event is not None and config is not None:
        notify_failure(config, event)
    return True


def release_job(
    session_factory: sessionmaker[Session], job_id: int, lease: str, *, reason: str,
    now: datetime.datetime | None = None,
) -> bool:  # fmt: skip
    """Give a job back to the queue without counting the attempt (a worker shutting down)."""
    now = _now(now)
    with session_factory() as session, write_transaction(session):
        job = _leased_job(session, job_id, lease)
        if job is None:
            return False
        _append_log(job, f"released: {reason}", now)
        job.status, job.lease, job.worker_id, job.attempts = "queued", None, None, max(0, job.attempts - 1)
        _detach_job(session, job, now)
    log.info("job %d released (%s)", job_id, reason)
    return True


def requeue_stale(
    session_factory: sessionmaker[Session], config: ServerConfig, now: datetime.datetime | None = None
) -> int:
    """Running jobs without a heartbeat for ``queue.job_timeout_s``: requeued (attempts kept), or failed
    when they used ``max_attempts``. Returns how many were handled."""
    now = _now(now)
    cutoff = now - datetime.timedelta(seconds=config.queue.job_timeout_s)
    n, events = 0, []
    with session_factory() as session, write_transaction(session):
        q = select(Job).where(Job.status == "running", Job.heartbeat_at < cutoff).order_by(Job.id)
        for job in session.scalars(_locked(session, q, skip_locked=True)).all():
            _append_log(job, f"lease expired: no heartbeat since {_iso(job.heartbeat_at)} "
                        f"(timeout {config.queue.job_timeout_s:g} s)", now)  # fmt: skip
            if job.attempts >= job.max_attempts:
                job.status, job.finished_at = "failed", now
                job.public_error = (f"the scorer stopped responding on attempt {job.attempts} of {job.max_attempts}; "
                                    "the host has been told")  # fmt: skip
                events.append(_failure_event(session, job, now))
            else:
                job.status, job.lease, job.worker_id = "queued", None, None
                job.public_error = (f"the worker scoring this stopped responding (attempt {job.attempts} of "
                                    f"{job.max_attempts}); queued again")  # fmt: skip
            _detach_job(session, job, now)
            n += 1
    if n:
        log.warning("requeued or failed %d stale jobs", n)
    for event in events:
        notify_failure(config, event)
    return n


def _detach_job(session: Session, job: Job, now: datetime.datetime) -> None:
    """After a job changed state: no worker points at it any more, and its submission follows it."""
    session.execute(update(Worker).where(Worker.current_job_id == job.id).values(current_job_id=None))
    session.flush()
    _sync_submission(session, job.submission_id, now)


def fail_retired_jobs(
    session_factory: sessionmaker[Session], config: ServerConfig, *, now: datetime.datetime | None = None
) -> int:
    """Queued and running jobs of phases no longer in ``config`` end as failed, with :func:`retired_error`.

    Called at server start-up and by every worker before it claims: a worker never claims (or dies
    on) such a job, and a worker still scoring one under an old config loses its lease. Returns how
    many jobs were failed.
    """
    now = _now(now)
    retired = select(Submission.id).where(Submission.phase.not_in([p.name for p in config.phases]))
    q = select(Job).where(Job.status.in_(("queued", "running")), Job.submission_id.in_(retired)).order_by(Job.id)
    with session_factory() as session:  # a read first: no write lock taken on every worker poll
        if session.scalar(select(func.count()).select_from(q.subquery())) == 0:
            return 0
    n = 0
    with session_factory() as session, write_transaction(session):
        for job in session.scalars(_locked(session, q, skip_locked=True)).all():
            sub = session.get(Submission, job.submission_id)
            phase = sub.phase if sub is not None else "?"
            _append_log(job, f"phase {phase!r} is not in the config; the job failed", now)
            job.status, job.finished_at, job.lease = "failed", now, None
            job.public_error = retired_error(phase)
            _detach_job(session, job, now)
            n += 1
    if n:
        log.warning("%d queued or running jobs of retired phases failed", n)
    return n


def _failure_event(session: Session, job: Job, now: datetime.datetime) -> dict[str, Any]:
    sub = session.get(Submission, job.submission_id)
    team = session.get(Team, sub.team_id) if sub is not None else None
    return {
        "event": "job_failed", "at": _iso(now), "job": job.id, "submission": sub.public_id if sub else None,
        "team": team.name if team else None, "phase": sub.phase if sub else None,
        "camera": sub.camera if sub else None, "evaluator_version": job.evaluator_version,
        "attempts": job.attempts, "max_attempts": job.max_attempts, "public_error": job.public_error,
        "host_log_tail": (job.host_log or "")[-4000:],
    }  # fmt: skip


def notify_failure(config: ServerConfig, event: dict[str, Any]) -> None:
    """Tell the host that a job failed for good, as ``config.notify`` says (nothing when it is off).

    The ``command`` runs with the event as JSON on stdin and as ``GRASPNET_PLANAR_EVENT`` (the JSON),
    ``GRASPNET_PLANAR_JOB``, ``GRASPNET_PLANAR_SUBMISSION``, ``GRASPNET_PLANAR_PHASE`` and
    ``GRASPNET_PLANAR_ERROR`` in its environment; the ``webhook_url`` gets the event as a JSON POST
    (``{"benchmark": ..., **event}``). Each waits at most ``notify.timeout_s``; a failing
    notification is logged and never raised (the job's outcome is already recorded).
    """
    notify = config.notify
    if not notify.enabled:
        return
    payload = {"benchmark": config.name, **event}
    body = json.dumps(payload)
    if notify.command:
        import subprocess

        env = {**os.environ, "GRASPNET_PLANAR_EVENT": body, "GRASPNET_PLANAR_JOB": str(event.get("job")),
               "GRASPNET_PLANAR_SUBMISSION": str(event.get("submission")),
               "GRASPNET_PLANAR_PHASE": str(event.get("phase")),
               "GRASPNET_PLANAR_ERROR": str(event.get("public_error"))}  # fmt: skip
        try:
            done = subprocess.run(list(notify.command), input=body.encode(), env=env, timeout=notify.timeout_s,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=False)  # fmt: skip
            if done.returncode:
                log.error("notify command %s exited %d: %s", notify.command[0], done.returncode,
                          done.stderr.decode(errors="replace")[-500:])  # fmt: skip
        except (OSError, subprocess.SubprocessError) as exc:
            log.error("notify command %s failed: %s", notify.command[0], exc)
    if notify.webhook_url:
        import httpx

        try:
            headers = {"Content-Type": "application/json", "User-Agent": "graspnet-planar"}
            response = httpx.post(notify.webhook_url, content=body, timeout=notify.timeout_s, headers=headers)
            if response.status_code >= 300:
                log.error("notify webhook answered %d", response.status_code)
        except httpx.HTTPError as exc:
            log.error("notify webhook %s failed: %s", notify.webhook_url, exc)


def failed_jobs(session: Session, *, limit: int = 50) -> list[dict[str, Any]]:
    """The most recent jobs that failed for good, newest first (host only: team names, host logs)."""
    q = (
        select(Job, Submission, Team.name)
        .join(Submission, Submission.id == Job.submission_id)
        .join(Team, Team.id == Submission.team_id)
        .where(Job.status == "failed")
        .order_by(Job.finished_at.desc(), Job.id.desc())
        .limit(limit)
    )
    return [{"job": j.id, "submission": s.public_id, "team": name, "phase": s.phase, "camera": s.camera,
             "attempts": j.attempts, "max_attempts": j.max_attempts, "finished_at": _iso(j.finished_at),
             "public_error": j.public_error, "host_log_tail": (j.host_log or "")[-2000:]}
            for j, s, name in session.execute(q).all()]  # fmt: skip


def register_worker(
    session_factory: sessionmaker[Session], worker_id: str, *, hostname: str, pid: int, evaluator_version: str
) -> None:
    """Record a worker start (a restarted worker of the same id starts afresh)."""
    now = utcnow()
    with session_factory() as session, write_transaction(session):
        worker = session.get(Worker, worker_id)
        if worker is None:
            session.add(Worker(id=worker_id, hostname=hostname, pid=pid, evaluator_version=evaluator_version,
                               started_at=now, heartbeat_at=now, jobs_done=0))  # fmt: skip
        else:
            worker.hostname, worker.pid, worker.evaluator_version = hostname, pid, evaluator_version
            worker.started_at = worker.heartbeat_at = now
            worker.stopped_at, worker.current_job_id = None, None


def worker_heartbeat(session_factory: sessionmaker[Session], worker_id: str) -> None:
    """The worker is alive (status page)."""
    with session_factory() as session, write_transaction(session):
        session.execute(update(Worker).where(Worker.id == worker_id).values(heartbeat_at=utcnow()))


def worker_stopped(session_factory: sessionmaker[Session], worker_id: str) -> None:
    """The worker exited cleanly."""
    with session_factory() as session, write_transaction(session):
        session.execute(update(Worker).where(Worker.id == worker_id).values(stopped_at=utcnow(), current_job_id=None))


# ----------------------------------------------------------------------------- host operations
def rerun(
    session: Session,
    config: ServerConfig,
    *,
    evaluator_version: str | None = None,
    submission_ids: list[str] | None = None,
    phase: str | None = None,
) -> int:
    """Queue new scoring jobs at ``evaluator_version`` (default: the configured one); returns how many.

    Takes the listed submissions (public ids; NotFound for unknown ones) or every submission, of
    ``phase`` if given; cancelled ones are skipped, and so are those with a result or an active
    job at that version. Queued jobs of other versions of the same submission are cancelled as
    superseded; results of other versions stay (history). Re-runs queue behind participants' jobs.
    """
    version = evaluator_version or config.evaluator_version
    if phase is not None:
        phase_or_404(config, phase)
    now = utcnow()
    n = 0
    with write_transaction(session):
        q = select(Submission).where(Submission.status != "cancelled")
        if phase is not None:
            q = q.where(Submission.phase == phase)
        if submission_ids is not None:
            wanted = set(submission_ids)
            q = q.where(Submission.public_id.in_(wanted))
        subs = list(session.scalars(q.order_by(Submission.id)))
        if submission_ids is not None and (missing := wanted - {s.public_id for s in subs}):
            raise NotFound(f"no such (or cancelled) submission{'s' * (len(missing) > 1)}: {', '.join(sorted(missing))}")
        for sub in subs:
            if configured_phase(config, sub.phase) is None:
                log.info("re-run: submission %s skipped: phase %r is retired", sub.public_id, sub.phase)
                continue
            active_q = select(func.count(Job.id)).where(
                Job.submission_id == sub.id, Job.evaluator_version == version, Job.status.in_(("queued", "running"))
            )
            active = session.scalar(active_q)
            if active or _result(session, sub.id, version) is not None:
                continue
            session.execute(
                update(Job)
                .where(Job.submission_id == sub.id, Job.status == "queued", Job.evaluator_version != version)
                .values(status="cancelled", finished_at=now, public_error=f"superseded by a re-run at {version}")
            )
            job = Job(submission_id=sub.id, evaluator_version=version, status="queued", attempts=0,
                      max_attempts=config.queue.max_attempts, priority=_RERUN_PRIORITY, created_at=now)  # fmt: skip
            session.add(job)
            session.flush()
            _sync_submission(session, sub.id, now)
            n += 1
    log.info("re-run: %d jobs queued at evaluator version %s", n, version)
    return n


def submissions_for_host(session: Session, *, phase: str | None = None) -> list[tuple[Submission, str]]:
    """Every submission with its team name (newest first), for the host's listings."""
    q = select(Submission, Team.name).join(Team, Team.id == Submission.team_id)
    if phase is not None:
        q = q.where(Submission.phase == phase)
    return [(s, n) for s, n in session.execute(q.order_by(Submission.id.desc())).all()]
