"""The job queue on SQLite and PostgreSQL: exclusive claims, lease fencing, requeue / retry / fail,
idempotent results, re-runs with history, and real workers: several processes scoring many
submissions exactly once, a worker killed mid-job whose job another finishes, SIGTERM, cancel."""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
from sqlalchemy import func, select

from benchmark.server import services
from benchmark.server.db import Job, Result, Submission, Worker, utcnow
from benchmark.server.worker import run_worker
from graspnet_planar.sources.graspnet import GraspNetDataset

from .conftest import phase

SCENE0 = phase("open", scenes=[0], cameras=["realsense"], max_per_day=50, max_total=100)


def report(ap: float) -> dict:
    return {"results": {"AP": ap / 100, "AP0.8": ap / 100, "AP0.4": ap / 100, "by_split": {}}}


def wait_for(predicate, what: str, timeout: float = 120.0):
    """Poll ``predicate`` until it returns something truthy (the timeout only guards against a hang)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _world(bench, config_path):
    b = bench(config_path)
    b.team("alpha")
    b.team("host", is_admin=True, is_host=True)
    return b


@pytest.fixture
def world(db_url, server_config, bench):
    """Both back ends: a phase of scene 0 (realsense), heartbeats every 0.5 s, leases of 3 s."""
    return _world(bench, server_config(db_url, phases=[SCENE0], queue={"heartbeat_s": 0.5, "job_timeout_s": 3}))


@pytest.fixture
def sqlite_world(server_config, bench):
    """The same on SQLite only (for worker behaviour that does not depend on the back end)."""
    return _world(bench, server_config(phases=[SCENE0], queue={"heartbeat_s": 0.5, "job_timeout_s": 3}))


def fake_queue(b, n: int, *, version: str | None = None) -> list[str]:
    """``n`` queued submissions with jobs (no artefact: for tests that never score); their public ids."""
    ids = []
    with b.sessions() as s, s.begin():
        team = services.get_team(s, "alpha")
        for _ in range(n):
            sub = Submission(public_id=uuid.uuid4().hex, team_id=team.id, phase="open", camera="realsense",
                             format="planar-v1", sha256="0" * 64, size_bytes=0, artefact="00/none.zip",
                             extra_data=False, is_baseline=False, status="queued", created_at=utcnow())  # fmt: skip
            s.add(sub)
            s.flush()
            version = version or b.config.evaluator_version
            s.add(Job(submission_id=sub.id, evaluator_version=version, status="queued", attempts=0,
                      max_attempts=b.config.queue.max_attempts, priority=0, created_at=utcnow()))  # fmt: skip
            ids.append(sub.public_id)
    return ids


def job_of(b, public_id: str) -> Job:
    with b.sessions() as s:
        return s.scalars(select(Job).join(Submission).where(Submission.public_id == public_id)
                         .order_by(Job.id.desc())).first()  # fmt: skip


def sub_of(b, public_id: str) -> Submission:
    with b.sessions() as s:
        return s.scalars(select(Submission).where(Submission.public_id == public_id)).one()


def count(b, model) -> int:
    with b.sessions() as s:
        return int(s.scalar(select(func.count(model.id))))


# ----------------------------------------------------------------------------- queue semantics
def test_claims_are_exclusive(world):
    b = world
    ids = fake_queue(b, 16)
    claimed: list[int] = []
    lock, barrier = threading.Lock(), threading.Barrier(4)

    def claimer(name: str) -> None:
        barrier.wait()
        while (job := services.claim_job(b.sessions, name, b.config)) is not None:
            with lock:
                claimed.append(job.job_id)

    threads = [threading.Thread(target=claimer, args=(f"w{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(claimed) == len(set(claimed)) == 16  # every job claimed, none twice
    with b.sessions() as s:
        jobs = s.scalars(select(Job)).all()
        assert {j.status for j in jobs} == {"running"} and {j.attempts for j in jobs} == {1}
        assert len({j.lease for j in jobs}) == 16
        assert {x.status for x in s.scalars(select(Submission))} == {"running"}
    assert services.claim_job(b.sessions, "late", b.config) is None and len(ids) == 16


def test_claim_order_and_versions(world):
    b = world
    first, second = fake_queue(b, 2)
    (other,) = fake_queue(b, 1, version="other-version")
    with b.sessions() as s, s.begin():
        s.get(Job, job_of(b, second).id).priority = 5
    assert services.claim_job(b.sessions, "w", b.config).public_id == second  # priority first
    assert services.claim_job(b.sessions, "w", b.config).public_id == first  # then the oldest
    assert services.claim_job(b.sessions, "w", b.config) is None  # never a job of another evaluator version
    assert (
        services.claim_job(b.sessions, "w", b.config.with_changes(evaluator_version="other-version")).public_id == other
    )


def test_lease_fencing_and_requeue(world):
    b = world
    (sid,) = fake_queue(b, 1)
    job = services.claim_job(b.sessions, "A", b.config)
    assert services.heartbeat(b.sessions, job.job_id, job.lease)
    assert services.requeue_stale(b.sessions, b.config) == 0  # fresh heartbeat: nothing to do
    later = utcnow() + dt.timedelta(seconds=b.config.queue.job_timeout_s + 1)
    assert services.requeue_stale(b.sessions, b.config, now=later) == 1
    requeued = job_of(b, sid)
    assert (requeued.status, requeued.attempts, requeued.lease, requeued.worker_id) == ("queued", 1, None, None)
    assert sub_of(b, sid).status == "queued" and "stopped responding" in sub_of(b, sid).public_error
    # the old owner can do nothing any more
    assert not services.heartbeat(b.sessions, job.job_id, job.lease)
    assert not services.complete_job(b.sessions, job.job_id, job.lease, report(10.0))
    assert not services.fail_job(b.sessions, job.job_id, job.lease, public_error="x", host_log="", retryable=True)
    again = services.claim_job(b.sessions, "B", b.config)
    assert again.job_id == job.job_id and again.attempts == 2 and again.lease != job.lease
    assert not services.complete_job(b.sessions, job.job_id, job.lease, report(10.0))  # still fenced
    assert services.complete_job(b.sessions, again.job_id, again.lease, report(30.0))
    assert not services.complete_job(b.sessions, again.job_id, again.lease, report(99.0))  # done: no second write
    assert count(b, Result) == 1 and sub_of(b, sid).status == "finished" and sub_of(b, sid).public_error is None
    with b.sessions() as s:
        assert s.scalars(select(Result)).one().metrics["all/AP"] == pytest.approx(30.0)
        assert "lease expired" in s.get(Job, job.job_id).host_log


def test_retries_then_failure_with_separate_logs(world):
    b = world
    crash, bad, stale = fake_queue(b, 3)
    for attempt in (1, 2, 3):
        job = services.claim_job(b.sessions, "w", b.config)
        assert job.public_id == crash and job.attempts == attempt
        assert services.fail_job(b.sessions, job.job_id, job.lease, retryable=True,
                                 public_error=f"the scorer failed (attempt {attempt} of 3); the host has been told",
                                 host_log=f"Traceback: secret detail {attempt}")  # fmt: skip
        assert job_of(b, crash).status == ("queued" if attempt < 3 else "failed")
    failed = sub_of(b, crash)
    assert (
        failed.status == "failed"
        and failed.public_error == "the scorer failed (attempt 3 of 3); the host has been told"
    )
    with b.sessions() as s:
        owner, host = services.get_team(s, "alpha"), services.get_team(s, "host")
        mine = services.submission_view(s, b.config, failed, viewer=owner)
        assert "secret detail" not in str(mine) and mine["attempts"] == 3
        log = services.submission_view(s, b.config, failed, viewer=host)["host_log"]
        assert [f"secret detail {i}" in log for i in (1, 2, 3)] == [True] * 3 and "attempt 2 of 3" in log
    job = services.claim_job(b.sessions, "w", b.config)  # a format problem: failed at once, never retried
    problems = [{"file": "scene_0000/realsense/0000.npy", "row": 3, "message": "non-finite d = nan"}]
    services.fail_job(b.sessions, job.job_id, job.lease, public_error="1 problem", host_log="tb", retryable=False,
                      problems=problems)  # fmt: skip
    assert sub_of(b, bad).status == "failed" and sub_of(b, bad).problems == problems and job_of(b, bad).attempts == 1
    # a job whose every attempt lost its worker fails too
    for _ in range(3):
        services.claim_job(b.sessions, "w", b.config)
        services.requeue_stale(b.sessions, b.config, now=utcnow() + dt.timedelta(hours=1))
    assert (
        job_of(b, stale).status == "failed" and "stopped responding on attempt 3 of 3" in sub_of(b, stale).public_error
    )


def test_release_does_not_count_the_attempt(world):
    b = world
    (sid,) = fake_queue(b, 1)
    job = services.claim_job(b.sessions, "w", b.config)
    assert services.release_job(b.sessions, job.job_id, job.lease, reason="shutting down")
    assert (job_of(b, sid).status, job_of(b, sid).attempts) == ("queued", 0) and sub_of(b, sid).status == "queued"
    assert not services.release_job(b.sessions, job.job_id, job.lease, reason="again")


def test_results_are_written_once_per_key(world):
    b = world
    (sid,) = fake_queue(b, 1)
    with b.sessions() as s, s.begin():  # a second job of the same (submission, evaluator version)
        sub = s.scalars(select(Submission).where(Submission.public_id == sid)).one()
        s.add(Job(submission_id=sub.id, evaluator_version=b.config.evaluator_version, status="queued", attempts=0,
                  max_attempts=3, priority=0, created_at=utcnow()))  # fmt: skip
    one, two = services.claim_job(b.sessions, "a", b.config), services.claim_job(b.sessions, "b", b.config)
    assert services.complete_job(b.sessions, two.job_id, two.lease, report(20.0))
    assert services.complete_job(b.sessions, one.job_id, one.lease, report(80.0))
    with b.sessions() as s:
        assert [r.metrics["all/AP"] for r in s.scalars(select(Result))] == [pytest.approx(20.0)]  # the first is kept
        assert {j.status for j in s.scalars(select(Job))} == {"done"}


def test_rerun_keeps_history(world):
    b = world
    old_cfg, new_cfg = b.config, b.config.with_changes(evaluator_version="v2")
    sid, waiting = fake_queue(b, 2)
    job = services.claim_job(b.sessions, "w", old_cfg)
    services.complete_job(b.sessions, job.job_id, job.lease, report(40.0))
    with b.sessions() as s:
        assert services.rerun(s, old_cfg, evaluator_version="v2", submission_ids=[sid]) == 1
        assert services.rerun(s, old_cfg, evaluator_version="v2", submission_ids=[sid]) == 0  # already queued
        with pytest.raises(services.NotFound, match="no such"):
            services.rerun(s, old_cfg, submission_ids=["f" * 32])
        with pytest.raises(services.NotFound):
            services.rerun(s, old_cfg, phase="nope")
    assert sub_of(b, sid).status == "queued"
    assert services.claim_job(b.sessions, "old", old_cfg).public_id == waiting  # old workers take only old jobs
    assert services.claim_job(b.sessions, "old", old_cfg) is None
    rerun_job = services.claim_job(b.sessions, "new", new_cfg)
    assert rerun_job.public_id == sid and rerun_job.evaluator_version == "v2"
    services.complete_job(b.sessions, rerun_job.job_id, rerun_job.lease, report(60.0))
    with b.sessions() as s:
        versions = sorted((r.evaluator_version, r.metrics["all/AP"]) for r in s.scalars(select(Result)))
        assert versions == [(old_cfg.evaluator_version, pytest.approx(40.0)), ("v2", pytest.approx(60.0))]
        assert services.leaderboard(s, old_cfg, "open", "realsense")["rows"][0]["scores"]["all/AP"] == pytest.approx(40)
        assert services.leaderboard(s, new_cfg, "open", "realsense")["rows"][0]["scores"]["all/AP"] == pytest.approx(60)
        host = services.get_team(s, "host")
        history = services.submission_view(s, new_cfg, sub_of(b, sid), viewer=host)["results"]
        assert [h["evaluator_version"] for h in history] == [old_cfg.evaluator_version, "v2"]
        assert services.rerun(s, new_cfg, submission_ids=[sid]) == 0  # has a v2 result
        (fresh,) = fake_queue(b, 1)
        assert services.rerun(s, old_cfg, evaluator_version="v2") == 2  # all: the running one and the fresh one
    superseded = job_of(b, fresh)
    assert superseded.evaluator_version == "v2" and superseded.priority < 0
    with b.sessions() as s:
        old_job = s.scalars(select(Job).join(Submission).where(Submission.public_id == fresh).order_by(Job.id)).first()
        assert old_job.status == "cancelled" and "superseded by a re-run at v2" in old_job.public_error


# ----------------------------------------------------------------------------- real workers
def accept(b, pred) -> str:
    with b.sessions() as s:
        return services.accept_submission(s, b.config, b.store, services.get_team(s, "alpha"), "open", pred).public_id


def test_worker_scores_and_reports_problems(sqlite_world, make_submission, tmp_path):
    b = sqlite_world
    good = accept(b, make_submission(scenes=(0,), n=4))
    assert run_worker(b.config, worker_id="w1", until_empty=True, poll_s=0.1) == 1
    done = sub_of(b, good)
    assert done.status == "finished" and done.started_at <= done.finished_at
    with b.sessions() as s:
        view = services.submission_view(s, b.config, done, viewer=None)
        assert set(view["scores"]) == {"all/AP", "all/AP0.8", "all/AP0.4"} and 0 <= view["scores"]["all/AP"] <= 100
        assert services.submission_report(s, b.config, done, viewer=None)["scenes"] == [0]
        assert s.get(Worker, "w1").jobs_done == 1 and s.get(Worker, "w1").stopped_at is not None
    # the evaluator finds problems (here: the worker's phase wants scene 1 too): failed, not retried
    strict = b.config.with_changes(phases=(dataclasses.replace(b.config.phases[0], scenes=(0, 1)),))
    bad = accept(b, make_submission(scenes=(0,), n=4, seed=3))
    run_worker(strict, worker_id="w2", until_empty=True, poll_s=0.1)
    failed = sub_of(b, bad)
    assert failed.status == "failed" and job_of(b, bad).attempts == 1
    assert any("missing" in p["message"] for p in failed.problems) and "upload.zip" in failed.public_error
    assert str(b.store.root) not in failed.public_error + str(failed.problems)
    # a broken scorer (no ground truth): retried, then failed; the traceback goes to the host log only
    broken = b.config.with_changes(ground_truth=tmp_path / "no-such-tree")
    crash = accept(b, make_submission(scenes=(0,), n=4, seed=4))
    assert run_worker(broken, worker_id="w3", until_empty=True, poll_s=0.1) == 3
    sub, job = sub_of(b, crash), job_of(b, crash)
    assert sub.status == "failed" and job.attempts == 3
    assert sub.public_error == "the scorer failed (attempt 3 of 3); the host has been told"
    assert job.host_log.count("Traceback") == 3 and "no-such-tree" in job.host_log


def test_implausible_rows_are_scored_with_warnings_shown_to_the_participant(sqlite_world, make_submission):
    """graspnet-1billion-v1 (the default phase's protocol) scores rows graspnetAPI scores; the
    submission's status says how many were implausible."""
    b = sqlite_world
    public_id = accept(b, make_submission(scenes=(0,), n=20, labels=True, behind_camera=2))
    assert run_worker(b.config, worker_id="w1", until_empty=True, poll_s=0.1) == 1
    done = sub_of(b, public_id)
    assert done.status == "finished"
    with b.sessions() as s:
        view = services.submission_view(s, b.config, done, viewer=None)
    views = len(GraspNetDataset(b.config.ground_truth).view_ids(0, "realsense"))
    assert view["warnings"]["count"] == 2 * views
    assert "fingertip depth" in view["warnings"]["first"][0] and view["scores"]["all/AP"] > 0


def test_a_worker_keeps_the_ground_truth_warm_between_jobs(sqlite_world, make_submission, caplog):
    """Three jobs in one worker: the scene is loaded by the first and reused by the next two (the
    serving scoring process says so in its result); the scores equal a cold worker's (one process
    per job, gt_cache_mb = 0)."""
    import logging

    b = sqlite_world
    assert b.config.queue.gt_cache_mb > 0  # the default
    subs = [make_submission(scenes=(0,), n=30, labels=True, seed=s) for s in (0, 5, 0)]
    ids = [accept(b, sub) for sub in subs]
    with caplog.at_level(logging.INFO, logger="benchmark.server.worker"):
        assert run_worker(b.config, worker_id="warm", until_empty=True, poll_s=0.1) == 3
    stats = [r.getMessage() for r in caplog.records if "ground truth of" in r.getMessage()]
    assert len(stats) == 3
    assert "1 scenes loaded, 0 reused" in stats[0]
    assert "0 scenes loaded, 1 reused" in stats[1] and "0 scenes loaded, 1 reused" in stats[2]
    started = [m for m in (r.getMessage() for r in caplog.records) if "scoring process" in m and "started" in m]
    assert len(started) == 1  # one serving process for the three jobs
    with b.sessions() as s:
        warm = [services.submission_view(s, b.config, sub_of(b, i), viewer=None)["scores"] for i in ids]
    assert warm[0] == warm[2] and warm[0]["all/AP"] > 0
    # a cold worker gives the same numbers
    cold_config = b.config.with_changes(queue=dataclasses.replace(b.config.queue, gt_cache_mb=0))
    cold_id = accept(b, subs[1])
    assert run_worker(cold_config, worker_id="cold", until_empty=True, poll_s=0.1) == 1
    with b.sessions() as s:
        assert services.submission_view(s, b.config, sub_of(b, cold_id), viewer=None)["scores"] == warm[1]


def start_worker(config_path: Path, name: str, log: Path, *extra: str) -> subprocess.Popen[bytes]:
    args = [sys.executable, "-m", "graspnet_planar", "worker", "--config", str(config_path), "--id", name,
            "--poll", "0.1", *extra]  # fmt: skip
    with open(log, "ab") as out:
        return subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)


@pytest.mark.slow
def test_several_workers_score_many_submissions_exactly_once(db_url, server_config, bench, make_submission, tmp_path):
    b = bench(server_config(db_url, phases=[SCENE0], queue={"heartbeat_s": 0.5, "job_timeout_s": 30}))
    b.team("alpha")
    ids = [accept(b, make_submission(scenes=(0,), n=3, seed=i)) for i in range(6)]
    log = tmp_path / "workers.log"
    procs = [start_worker(b.config_path, f"w{i}", log, "--until-empty") for i in range(3)]
    try:
        for p in procs:
            assert p.wait(300) == 0, log.read_text()
    finally:
        for p in procs:
            stop(p)
    with b.sessions() as s:
        jobs = s.scalars(select(Job)).all()
        assert len(jobs) == 6 and {j.status for j in jobs} == {"done"} and {j.attempts for j in jobs} == {1}
        assert s.scalar(select(func.count(Result.id))) == 6
        assert {x.status for x in s.scalars(select(Submission))} == {"finished"}
        assert sum(w.jobs_done for w in s.scalars(select(Worker))) == 6  # each job scored once, by one worker
    assert all(sub_of(b, i).status == "finished" for i in ids)


@pytest.mark.slow
def test_killed_worker_job_is_finished_by_another(db_url, server_config, bench, make_submission, tmp_path):
    b = bench(server_config(db_url, phases=[SCENE0], queue={"heartbeat_s": 0.5, "job_timeout_s": 3}))
    b.team("alpha")
    sid = accept(b, make_submission(scenes=(0,), n=3))
    log = tmp_path / "a.log"
    victim = start_worker(b.config_path, "A", log)
    try:
        wait_for(lambda: job_of(b, sid).status == "running" and job_of(b, sid).worker_id == "A", "worker A's claim")
        os.killpg(victim.pid, signal.SIGKILL)  # mid-job: the worker dies without a word
        victim.wait(30)
    finally:
        stop(victim)
    assert job_of(b, sid).status == "running"  # still looks busy until its lease expires

    def finished_by_b() -> bool:
        run_worker(b.config, worker_id="B", once=True, poll_s=0.1)
        return job_of(b, sid).status == "done"

    wait_for(finished_by_b, "worker B to take the job over")
    job = job_of(b, sid)
    assert job.attempts == 2 and job.worker_id == "B" and "lease expired" in job.host_log
    assert count(b, Result) == 1 and sub_of(b, sid).status == "finished"


@pytest.mark.slow
def test_sigterm_releases_the_job_and_cancel_stops_it(server_config, bench, make_submission, tmp_path):
    b = bench(server_config(phases=[SCENE0], queue={"heartbeat_s": 0.5, "job_timeout_s": 3}))
    b.team("alpha")
    sid = accept(b, make_submission(scenes=(0,), n=3))
    log = tmp_path / "w.log"
    worker = start_worker(b.config_path, "T", log)
    try:
        wait_for(lambda: job_of(b, sid).status == "running", "the claim")
        os.kill(worker.pid, signal.SIGTERM)
        assert worker.wait(60) == 0, log.read_text()
    finally:
        stop(worker)
    job = job_of(b, sid)
    assert (job.status, job.attempts, job.worker_id) == ("queued", 0, None) and "shutting down" in job.host_log
    with b.sessions() as s:
        assert s.get(Worker, "T").stopped_at is not None
    # cancelling a running submission: the worker loses its lease, stops scoring, writes nothing
    worker = start_worker(b.config_path, "C", log, "--until-empty")
    try:
        wait_for(lambda: job_of(b, sid).status == "running", "the claim")
        with b.sessions() as s:
            services.cancel_submission(s, services.get_team(s, "alpha"), sid)
        assert worker.wait(60) == 0
    finally:
        stop(worker)
    assert job_of(b, sid).status == "cancelled" and sub_of(b, sid).status == "cancelled" and count(b, Result) == 0
    assert "lease was lost" in log.read_text()
