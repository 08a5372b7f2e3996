"""Business rules on SQLite and PostgreSQL: accounts, accepting uploads, atomic quotas, visibility,
leaderboard ranking, ties and baselines, cancelling, the status summary."""

from __future__ import annotations

import datetime as dt
import json
import stat
import threading
import zipfile

import pytest
from sqlalchemy import func, select, text

from benchmark.server import services
from benchmark.server.auth import hash_token
from benchmark.server.db import Job, Result, Submission, Token

from .conftest import phase

T0 = dt.datetime(2026, 6, 1, 9, 0, tzinfo=dt.UTC)


def report(ap: float, ap08: float | None = None, ap04: float | None = None) -> dict:
    """A minimal report JSON with overall AP numbers (fractions, as the evaluator writes them)."""
    ap08, ap04 = ap if ap08 is None else ap08, ap if ap04 is None else ap04
    return {"results": {"AP": ap / 100, "AP0.8": ap08 / 100, "AP0.4": ap04 / 100, "by_split": {}}}


def score(b, aps: dict[str, float]) -> None:
    """Claim every queued job and complete it with a fake report of the given AP (by public id)."""
    while (job := services.claim_job(b.sessions, "test", b.config)) is not None:
        assert services.complete_job(b.sessions, job.job_id, job.lease, report(aps[job.public_id]))


@pytest.fixture
def world(db_url, server_config, bench):
    """A migrated database on each back end with an open public phase, a blind one and a closed one."""
    closed = phase("closed", end=dt.datetime(2021, 1, 1, tzinfo=dt.UTC))
    b = bench(server_config(db_url, phases=[phase("open", max_per_day=3, max_total=5), phase("blind",
              visibility="blind"), closed, phase("later", start=dt.datetime(2098, 1, 1, tzinfo=dt.UTC))]))  # fmt: skip
    for name in ("alpha", "beta", "gamma"):
        b.team(name)
    b.team("host", is_admin=True, is_host=True)
    return b


def team(b, session, name):
    return services.get_team(session, name)


def submit(b, session, who, pred, phase_name="open", **kw):
    return services.accept_submission(session, b.config, b.store, team(b, session, who), phase_name, pred, **kw)


def rewrite_meta(pred, **changes):
    """A copy of a submission zip whose submission.json has ``changes``."""
    out = pred.with_name(pred.stem + "-meta.zip")
    with zipfile.ZipFile(pred) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "submission.json":
                data = json.dumps({**json.loads(data), **changes}).encode()
            dst.writestr(info, data)
    return out


# ----------------------------------------------------------------------------- accounts
def test_tokens_are_stored_hashed_and_checked(world):
    b = world
    with b.sessions() as s:
        token = b.tokens["alpha"]
        assert token.startswith("gpp_") and len(token) > 40
        assert services.authenticate(s, token).name == "alpha"
        row = s.scalars(select(Token).join(Token.team).where(Token.sha256 == hash_token(token))).one()
        assert row.prefix == token[:12] and row.last_used_at is not None
        dump = " ".join(str(v) for r in s.execute(text("SELECT * FROM tokens")).all() for v in r)
        assert token not in dump and token[12:] not in dump  # only the hash and the prefix are kept
        for bad in (None, "", "gpp_" + "x" * 43, token[:-1], "Bearer " + token, token + "x" * 200):
            with pytest.raises(services.Unauthorized):
                services.authenticate(s, bad)
        second = services.issue_token(s, team(b, s, "alpha"))
        assert services.revoke_tokens(s, team(b, s, "alpha"), prefix=token) == 1
        with pytest.raises(services.Unauthorized, match="invalid API token"):
            services.authenticate(s, token)
        assert services.authenticate(s, second).name == "alpha"


def test_team_names(world):
    with world.sessions() as s:
        with pytest.raises(services.Conflict, match="exists"):
            services.create_team(s, "alpha")
        for bad in ("", " lead", "trail ", "a/b", "<script>", "x" * 65, "é"):
            with pytest.raises(services.Invalid):
                services.create_team(s, bad)
        assert services.create_team(s, "Team 7.b_c-d").name == "Team 7.b_c-d"
        assert [t.name for t in services.list_teams(s)] == ["Team 7.b_c-d", "alpha", "beta", "gamma", "host"]
        with pytest.raises(services.NotFound):
            services.get_team(s, "nobody")


# ----------------------------------------------------------------------------- accepting uploads
def test_accept_valid_submission(world, make_submission):
    b, pred = world, make_submission(method="from json", meta={"paper_url": "https://example.org/p.pdf"})
    with b.sessions() as s:
        sub = submit(b, s, "alpha", pred, code_url="https://example.org/code", now=T0)
        assert sub.status == "queued" and sub.camera == "realsense" and sub.format == "planar-v1"
        assert (sub.method, sub.paper_url, sub.code_url) == ("from json", "https://example.org/p.pdf",
                                                             "https://example.org/code")  # fmt: skip
        stored = b.store.path(sub.sha256)
        assert stored.read_bytes() == pred.read_bytes() and sub.size_bytes == pred.stat().st_size
        assert not stored.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH)
        job = s.scalars(select(Job).where(Job.submission_id == sub.id)).one()
        assert (job.status, job.evaluator_version, job.attempts) == ("queued", b.config.evaluator_version, 0)
        again = submit(b, s, "beta", pred, method="mine", now=T0)  # the same bytes: stored once
        assert again.artefact == sub.artefact and again.method == "mine"
        view = services.submission_view(s, b.config, again, viewer=team(b, s, "beta"))
        assert view["queue_position"] == 2 and view["status"] == "queued" and view["scores"] is None
        assert view["created_at"] == "2026-06-01T09:00:00+00:00" and "host_log" not in view
    assert not list(b.store.tmp.iterdir())


def test_invalid_upload_reports_every_problem_and_keeps_nothing(world, make_submission):
    b = world
    cases = [
        (make_submission(drop_views=2, bad_rows=3), ["missing", "non-finite"]),
        (make_submission(camera="kinect", scenes=(0,)), ["missing"]),  # scene 1 missing
        (rewrite_meta(make_submission(), extra_data="yes"), ['"extra_data" must be true or false']),
    ]
    with b.sessions() as s:
        for pred, expected in cases:
            with pytest.raises(services.Invalid) as info:
                submit(b, s, "alpha", pred)
            messages = " | ".join(p["message"] for p in info.value.problems)
            assert all(e in messages for e in expected), messages
            assert all(set(p) == {"file", "row", "message"} for p in info.value.problems)
        garbage = b.store.root.parent / "garbage.zip"
        garbage.write_bytes(b"not a zip at all")
        with pytest.raises(services.Invalid) as info:
            submit(b, s, "alpha", garbage)
        assert info.value.problems[0]["file"] == "upload.zip" and "not a readable zip" in info.value.problems[0][
            "message"]  # fmt: skip
        assert str(b.store.root) not in str(info.value.problems)  # server paths never reach the participant
        with pytest.raises(services.Invalid, match="metadata"):
            submit(b, s, "alpha", cases[0][0], paper_url="javascript:alert(1)")
        assert s.scalar(select(func.count(Submission.id))) == 0 and s.scalar(select(func.count(Job.id))) == 0
    assert [p for p in b.store.root.rglob("*") if p.is_file()] == []  # nothing stored, no temp left


def test_camera_must_be_one_of_the_phase(db_url, server_config, bench, make_submission):
    b = bench(server_config(db_url, phases=[phase("rs", cameras=["realsense"])]))
    b.team("alpha")
    with b.sessions() as s, pytest.raises(services.Invalid) as info:
        submit(b, s, "alpha", make_submission(camera="kinect"), "rs")
    assert info.value.problems == [{"file": "submission.json", "row": None,
                                    "message": "\"camera\" is 'kinect'; phase 'rs' accepts realsense"}]  # fmt: skip


def test_upload_cap(world):
    b = world.config.with_changes(upload_limit_mb=1)
    with world.sessions() as s:
        chunks = (b"\0" * 65536 for _ in range(17))  # 1.06 MiB
        with pytest.raises(services.TooLarge, match="over the limit of 1 MiB") as info:
            services.accept_submission(s, b, world.store, team(world, s, "alpha"), "open", chunks)
        assert info.value.status == 413 and info.value.limit_bytes == 2**20
    assert not list(world.store.tmp.iterdir())


def test_phase_window_and_freeze(world, make_submission):
    b, pred = world, make_submission()
    with b.sessions() as s:
        with pytest.raises(services.PhaseClosed, match="closed at 2021-01-01"):
            submit(b, s, "alpha", pred, "closed")
        with pytest.raises(services.PhaseClosed, match="opens at 2098-01-01"):
            submit(b, s, "alpha", pred, "later")
        with pytest.raises(services.NotFound):
            submit(b, s, "alpha", pred, "nope")
        services.freeze_phase(s, b.config, "open")
        with pytest.raises(services.PhaseClosed, match="frozen"):
            submit(b, s, "alpha", pred)
        assert not services.phase_view(s, b.config, "open")["open"]
        services.freeze_phase(s, b.config, "open", frozen=False)
        submit(b, s, "alpha", pred)
        # the host may add baselines outside the window; participants may not add baselines at all
        assert submit(b, s, "host", pred, "closed", is_baseline=True).is_baseline
        with pytest.raises(services.Forbidden):
            submit(b, s, "alpha", pred, is_baseline=True)


# ----------------------------------------------------------------------------- quotas
def test_quota_per_day_and_total(world, make_submission):
    b, pred = world, make_submission()
    with b.sessions() as s:
        for i in range(3):
            submit(b, s, "alpha", pred, now=T0 + dt.timedelta(minutes=i))
        q = services.quota_status(s, b.config, team(b, s, "alpha"), "open", now=T0)
        assert q == {"used_today": 3, "max_per_day": 3, "used_total": 3, "max_total": 5, "remaining_today": 0,
                     "resets_at": "2026-06-02T00:00:00+00:00"}  # fmt: skip
        with pytest.raises(services.QuotaExceeded, match="used its 3 submissions of today") as info:
            submit(b, s, "alpha", pred, now=T0 + dt.timedelta(hours=14, minutes=59))
        assert info.value.status == 429 and info.value.reset_at == dt.datetime(2026, 6, 2, tzinfo=dt.UTC)
        assert info.value.remaining["remaining_today"] == 0
        submit(b, s, "beta", pred, now=T0)  # quotas are per team
        # failed and cancelled submissions do not count
        first = services.list_submissions(s, team(b, s, "alpha"))[-1]
        services.cancel_submission(s, team(b, s, "alpha"), first.public_id)
        job = services.claim_job(b.sessions, "w", b.config)
        assert job is not None and job.public_id != first.public_id
        services.fail_job(b.sessions, job.job_id, job.lease, public_error="bad", host_log="", retryable=False)
        failed = s.scalars(select(Submission).where(Submission.id == job.submission_id)).one()
        s.refresh(failed)
        assert failed.status == "failed"
        used = 3 - (failed.team.name == "alpha") - 1
        assert services.quota_status(s, b.config, team(b, s, "alpha"), "open", now=T0)["used_today"] == used
        # the next UTC day: a fresh daily quota, until the phase total (5) is used up
        day2, day3 = T0 + dt.timedelta(days=1), T0 + dt.timedelta(days=2)
        for day in (day2, day3):
            while services.quota_status(s, b.config, team(b, s, "alpha"), "open", now=day)["remaining_today"]:
                submit(b, s, "alpha", pred, now=day)
        assert services.quota_status(s, b.config, team(b, s, "alpha"), "open", now=day2)["used_today"] == 3
        q = services.quota_status(s, b.config, team(b, s, "alpha"), "open", now=day3)
        assert q["used_total"] == 5 and q["resets_at"] is None and q["used_today"] < 3
        with pytest.raises(services.QuotaExceeded, match="used all 5 submissions") as info:
            submit(b, s, "alpha", pred, now=day3 + dt.timedelta(days=1))
        assert info.value.reset_at is None
        # baselines never count
        for _ in range(4):
            submit(b, s, "host", pred, is_baseline=True, now=T0)
        assert services.quota_status(s, b.config, team(b, s, "host"), "open", now=T0)["used_today"] == 0


@pytest.mark.slow
def test_quota_check_is_atomic_under_concurrency(world, make_submission):
    b, pred = world, make_submission(n=5)
    n_threads, outcomes, barrier = 6, [], threading.Barrier(6)

    def attempt() -> None:
        with b.sessions() as s:
            me = team(b, s, "gamma")
            s.commit()
            barrier.wait()
            try:
                services.accept_submission(s, b.config, b.store, me, "open", pred, now=T0)
                outcomes.append("ok")
            except services.QuotaExceeded:
                outcomes.append("quota")
            except Exception as exc:
                outcomes.append(repr(exc))

    threads = [threading.Thread(target=attempt) for _ in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(outcomes) == ["ok"] * 3 + ["quota"] * 3, outcomes
    with b.sessions() as s:
        assert s.scalar(select(func.count(Submission.id))) == 3 and s.scalar(select(func.count(Job.id))) == 3


# ----------------------------------------------------------------------------- visibility
def test_teams_see_only_their_own(world, make_submission):
    b, pred = world, make_submission()
    with b.sessions() as s:
        mine = submit(b, s, "alpha", pred)
        alpha, beta, host = team(b, s, "alpha"), team(b, s, "beta"), team(b, s, "host")
        assert services.get_submission(s, alpha, mine.public_id).id == mine.id
        for viewer, sid in ((beta, mine.public_id), (None, mine.public_id), (alpha, "0" * 32), (alpha, "../x"),
                            (alpha, mine.public_id.upper())):  # fmt: skip
            with pytest.raises(services.NotFound, match="no such submission"):
                services.get_submission(s, viewer, sid)
        with pytest.raises(services.NotFound):
            services.cancel_submission(s, beta, mine.public_id)
        assert services.get_submission(s, host, mine.public_id).id == mine.id  # the host sees all
        assert [x.id for x in services.list_submissions(s, alpha)] == [mine.id]
        assert services.list_submissions(s, beta) == [] and services.list_submissions(s, alpha, "blind") == []
        host_view = services.submission_view(s, b.config, mine, viewer=host)
        assert "host_log" in host_view and "host_log" not in services.submission_view(s, b.config, mine, viewer=alpha)


def test_blind_scores_hidden_until_reveal(world, make_submission):
    b, pred = world, make_submission()
    with b.sessions() as s:
        sub = submit(b, s, "alpha", pred, "blind")
        score(b, {sub.public_id: 42.0})
        s.refresh(sub)
        alpha, beta, host = team(b, s, "alpha"), team(b, s, "beta"), team(b, s, "host")
        assert sub.status == "finished"
        for viewer in (alpha, beta, None):  # not even the owner sees a blind score
            view = services.submission_view(s, b.config, sub, viewer=viewer)
            assert view["scores"] is None and view["scores_hidden"]
            board = services.leaderboard(s, b.config, "blind", "realsense", viewer=viewer)
            assert board["hidden"] and board["rows"] == []
            with pytest.raises(services.NotFound):
                services.submission_report(s, b.config, sub, viewer=viewer)
        assert services.submission_view(s, b.config, sub, viewer=host)["scores"]["all/AP"] == pytest.approx(42.0)
        host_board = services.leaderboard(s, b.config, "blind", "realsense", viewer=host)
        assert host_board["hidden"] and [r["team"] for r in host_board["rows"]] == ["alpha"]
        assert services.phase_view(s, b.config, "blind")["scores_hidden"]
        services.reveal_phase(s, b.config, "blind")
        services.reveal_phase(s, b.config, "blind")  # idempotent
        board = services.leaderboard(s, b.config, "blind", "realsense", viewer=None)
        assert not board["hidden"] and board["rows"][0]["scores"]["all/AP"] == pytest.approx(42.0)
        assert services.submission_view(s, b.config, sub, viewer=alpha)["scores"]["all/AP"] == pytest.approx(42.0)
        assert services.submission_report(s, b.config, sub, viewer=beta)["results"]["AP"] == pytest.approx(0.42)


# ----------------------------------------------------------------------------- leaderboards
def test_ranking_best_per_team_ties_and_baselines(world, make_submission):
    b, pred = world, make_submission()
    aps = {}
    with b.sessions() as s:

        def add(who, ap, minute, **kw):
            sub = submit(b, s, who, pred, now=T0 + dt.timedelta(minutes=minute), **kw)
            aps[sub.public_id] = ap
            return sub

        a_low, a_best = add("alpha", 40.0, 0, method="a1"), add("alpha", 50.0, 1, method="a2")
        b_tie = add("beta", 50.0, 2, method="b1", code_url="https://example.org/b")
        add("gamma", 30.0, 3, method='=HYPERLINK("http://evil")')
        base = add("host", 45.0, 4, method="reference net", is_baseline=True)
        add("host", 99.0, 5, method="host's own try")  # the host is never ranked (unless a baseline)
        add("host", 20.0, 6, method="weak baseline", is_baseline=True)
        cancelled = add("gamma", 99.0, 7)
        kinect = submit(b, s, "beta", make_submission(camera="kinect"), now=T0)
        aps[kinect.public_id] = 10.0
        services.cancel_submission(s, team(b, s, "gamma"), cancelled.public_id)
        score(b, aps)
        board = services.leaderboard(s, b.config, "open", "realsense")
        rows = [(r["rank"], r["team"], r["method"], r["baseline"]) for r in board["rows"]]
        assert rows == [
            (1, "alpha", "a2", False),  # alpha's best; ties with beta and was earlier
            (2, "beta", "b1", False),
            (None, "host", "reference net", True),  # pinned: listed where it scores, not ranked
            (3, "gamma", '=HYPERLINK("http://evil")', False),
            (None, "host", "weak baseline", True),
        ]
        top = board["rows"][0]
        assert top["submission_id"] == a_best.public_id and top["submitted_at"] == "2026-06-01T09:01:00+00:00"
        assert top["scores"] == {"all/AP": pytest.approx(50.0), "all/AP0.8": pytest.approx(50.0),
                                 "all/AP0.4": pytest.approx(50.0)}  # fmt: skip
        assert [c["key"] for c in board["columns"]] == ["all/AP", "all/AP0.8", "all/AP0.4"]
        assert board["rows"][1]["code_url"] == "https://example.org/b" and a_low.public_id not in str(board)
        assert base.public_id in str(board) and b_tie.public_id in str(board)
        assert [r["team"] for r in services.leaderboard(s, b.config, "open", "kinect")["rows"]] == ["beta"]
        with pytest.raises(services.NotFound):
            services.leaderboard(s, b.config, "open", "zed")
        lines = services.leaderboard_csv(board).splitlines()
        assert lines[0].startswith("rank,team,method,baseline") and lines[1].startswith("1,alpha,a2,False")
        assert lines[1].endswith(",50.00,50.00,50.00") and len(lines) == 6
        assert "'=HYPERLINK" in lines[4]  # a formula is defused for spreadsheets
        # another evaluator version sees none of these results (never mixed)
        other = b.config.with_changes(evaluator_version="other")
        assert services.leaderboard(s, other, "open", "realsense")["rows"] == []


def test_columns_follow_the_phase_splits():
    from benchmark.server.config import PhaseConfig

    p = PhaseConfig(
        "p", "P", T0, T0 + dt.timedelta(days=1), "custom", (100, 101, 170), ("kinect",), "graspnet-1billion-v1"
    )
    keys = [c["key"] for c in services.leaderboard_columns(p)]
    assert keys == ["all/AP", "all/AP0.8", "all/AP0.4", "test_seen/AP", "test_seen/AP0.8", "test_seen/AP0.4",
                    "test_novel/AP", "test_novel/AP0.8", "test_novel/AP0.4"]  # fmt: skip
    metrics = services.metrics_from_report({"results": {"AP": 0.5, "AP0.8": 0.6, "AP0.4": 0.4, "by_split": {
        "test_seen": {"AP": 0.25, "AP0.8": 0.3, "AP0.4": 0.2}}}})  # fmt: skip
    assert metrics["all/AP"] == pytest.approx(50.0) and metrics["test_seen/AP0.8"] == pytest.approx(30.0)


# ----------------------------------------------------------------------------- cancel, status
def test_cancel_and_status(world, make_submission):
    b, pred = world, make_submission()
    with b.sessions() as s:
        first, second = submit(b, s, "alpha", pred), submit(b, s, "beta", pred)
        submit(b, s, "gamma", pred, "blind")
        services.register_worker(b.sessions, "w1", hostname="h", pid=1, evaluator_version="v")
        job = services.claim_job(b.sessions, "w1", b.config)
        assert job.public_id == first.public_id
        st = services.status(s, b.config)
        assert st["queue"]["length"] == 2 and st["queue"]["by_phase"] == {"open": 1, "blind": 1}
        assert [r["job"] for r in st["running"]] == [job.job_id] and st["running"][0]["worker"] == "w1"
        assert st["workers"][0]["id"] == "w1" and st["workers"][0]["alive"] and st["workers"][0]["current_job"]
        assert "alpha" not in str(st)  # no team names on the public status page
        view = services.submission_view(s, b.config, second, viewer=None)
        assert view["queue_position"] == 1
        cancelled = services.cancel_submission(s, team(b, s, "alpha"), first.public_id)  # running → cancelled
        assert cancelled.status == "cancelled" and cancelled.finished_at is not None
        assert not services.heartbeat(b.sessions, job.job_id, job.lease)  # the worker learns it lost the job
        assert not services.complete_job(b.sessions, job.job_id, job.lease, report(10.0))
        assert s.scalar(select(func.count(Result.id))) == 0
        with pytest.raises(services.Conflict, match="is cancelled"):
            services.cancel_submission(s, team(b, s, "alpha"), first.public_id)
        services.worker_stopped(b.sessions, "w1")
        assert not services.status(s, b.config)["workers"][0]["alive"]
        me = services.me_view(s, b.config, team(b, s, "alpha"))
        assert me["team"] == "alpha" and me["quotas"]["open"]["used_total"] == 0  # cancelled: not counted
        assert [p["name"] for p in services.list_phases(s, b.config)] == ["open", "blind", "closed", "later"]
