"""The scoring worker: claims jobs from the database, scores each in a child process, records the outcome.

One loop per worker process (``graspnet-planar worker --config F``): requeue stale jobs → claim
the next job of this worker's evaluator version → score it in a **child process**
(:mod:`benchmark.server.scoring_child`: a fresh interpreter, as multiprocessing's ``spawn`` gives,
but started with ``python -m`` so it never re-runs the caller's ``__main__``; it holds no database
connection and can be killed at any time, with its whole process group) while a thread renews the
job's lease every ``queue.heartbeat_s`` → record the result or the failure. Only the parent writes
to the database, and only while its lease holds.

Outcomes of one attempt:

- the report → :func:`~benchmark.server.services.complete_job` (idempotent, fenced by the lease);
- :class:`~graspnet_planar.errors.SubmissionError` (the submission does not validate) → failed, not
  retried; the participant sees the message and every problem;
- any other exception, a crashed child (killed, out of memory) or a run past ``queue.max_runtime_s``
  → retried up to ``queue.max_attempts``; the participant reads "the scorer failed (attempt i of
  n); the host has been told", the host log keeps the traceback;
- the lease is lost (the job was cancelled or requeued after a missed heartbeat) → the child is
  killed and nothing is written;
- SIGTERM/SIGINT → the child is stopped and the job released (requeued, the attempt not counted),
  then the worker exits.

Several workers (on one or several machines) share one database; PostgreSQL row locks or SQLite's
write lock make every claim exclusive.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from sqlalchemy.exc import OperationalError

from benchmark.server import services
from benchmark.server.config import ServerConfig
from benchmark.server.db import check_schema, make_engine, session_factory

__all__ = ["run_worker"]

log = logging.getLogger(__name__)

_POLL_CHILD_S = 0.2
_KILL_GRACE_S = 5.0


def _stop_child(proc: subprocess.Popen[bytes]) -> None:
    """Stop the child and anything it started (its own process group)."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(_KILL_GRACE_S)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)  # also grandchildren of a --jobs pool
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(_KILL_GRACE_S)


def _tail(path: Path, limit: int = 20_000) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    return text[-limit:]


class _ServingChild:
    """A scoring process that serves one job after another (``scoring_child --serve``), so the
    scenes' ground truth stays warm between jobs; its output goes to one log file."""

    def __init__(self, folder: Path, memory_limit_mb: int, jobs: int) -> None:
        self.log_path = folder / f"scoring-{uuid.uuid4().hex[:8]}.log"
        self.jobs_done = 0
        with open(self.log_path, "ab") as out:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "benchmark.server.scoring_child", "--serve", str(memory_limit_mb), str(jobs)],
                stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_size(self) -> int:
        try:
            return self.log_path.stat().st_size
        except OSError:
            return 0

    def log_since(self, offset: int, limit: int = 20_000) -> str:
        try:
            with open(self.log_path, "rb") as f:
                f.seek(offset)
                return f.read().decode(errors="replace")[-limit:]
        except OSError:
            return ""

    def submit(self, task: Path, result: Path) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write((json.dumps([str(task), str(result)]) + "\n").encode())
        self.proc.stdin.flush()

    def close(self) -> None:
        """End the process (stdin closed: it finishes; then the process group is stopped) and drop its log."""
        with contextlib.suppress(OSError, ValueError):
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(1.0)
        _stop_child(self.proc)
        with contextlib.suppress(OSError):
            self.log_path.unlink()


# ----------------------------------------------------------------------------- one job
class _Worker:
    def __init__(self, config: ServerConfig, worker_id: str, jobs: int, parent_pid: int | None = None) -> None:
        self.config, self.worker_id, self.jobs, self.parent_pid = config, worker_id, jobs, parent_pid
        self.engine = make_engine(config.database)
        check_schema(self.engine, config_path=config.path)
        self.sessions = session_factory(self.engine)
        self.stop = threading.Event()
        self._child: _ServingChild | None = None
        self._child_dir: Path | None = None

    def close(self) -> None:
        """Stop the serving scoring process, if any."""
        if self._child is not None:
            self._child.close()
            self._child = None
        if self._child_dir is not None:
            import shutil

            shutil.rmtree(self._child_dir, ignore_errors=True)
            self._child_dir = None

    def _serving_child(self) -> _ServingChild:
        child = self._child
        if child is not None and (not child.alive() or child.jobs_done >= self.config.queue.child_max_jobs):
            child.close()
            child = None
        if child is None:
            if self._child_dir is None:
                self._child_dir = Path(tempfile.mkdtemp(prefix=f"graspnet-planar-worker-{os.getpid()}-"))
            child = _ServingChild(self._child_dir, self.config.queue.memory_limit_mb, self.jobs)
            log.info("worker %s: scoring process %d started (warm ground truth, up to %d MiB)", self.worker_id,
                     child.proc.pid, self.config.queue.gt_cache_mb)  # fmt: skip
        self._child = child
        return child

    def stopping(self) -> bool:
        """Asked to stop (a signal), or the process that started this worker is gone (``parent_pid``)."""
        if self.parent_pid is not None and os.getppid() != self.parent_pid and not self.stop.is_set():
            log.warning("worker %s: its parent process %d is gone; stopping", self.worker_id, self.parent_pid)
            self.stop.set()
        return self.stop.is_set()

    def _heartbeats(self, job: services.ClaimedJob, finished: threading.Event, lost: threading.Event) -> None:
        while not finished.wait(self.config.queue.heartbeat_s):
            try:
                if not services.heartbeat(self.sessions, job.job_id, job.lease):
                    lost.set()
                    return
                services.worker_heartbeat(self.sessions, self.worker_id)
            except Exception:  # a database hiccup: keep trying; the lease timeout decides
                log.exception("job %d: heartbeat failed", job.job_id)

    def run_job(self, job: services.ClaimedJob) -> str:
        """Score one claimed job; returns the outcome (done, invalid, retry, lost, released)."""
        phase = services.configured_phase(self.config, job.phase)
        if phase is None:  # retired between the claim and now (claim_job only takes configured phases)
            ok = services.fail_job(self.sessions, job.job_id, job.lease, public_error=services.retired_error(job.phase),
                                   host_log=f"phase {job.phase!r} is not in this worker's config", retryable=False)
            return "retired" if ok else self._lease_lost(job, "nothing recorded")
        task = {
            "ground_truth": str(self.config.ground_truth), "artefact": str(job.artefact), "camera": job.camera,
            "scenes": list(phase.scenes), "split": phase.split, "protocol": phase.protocol, "jobs": self.jobs,
            "memory_limit_mb": self.config.queue.memory_limit_mb, "gt_cache_mb": self.config.queue.gt_cache_mb,
        }  # fmt: skip
        if self.config.queue.gt_cache_mb > 0:
            return self._run_warm(job, task)
        with tempfile.TemporaryDirectory(prefix=f"graspnet-planar-job{job.job_id}-") as tmp:
            folder = Path(tmp)
            (folder / "task.json").write_text(json.dumps(task))
            result, output = folder / "result.json", folder / "output.log"
            finished, lost = threading.Event(), threading.Event()
            beat = threading.Thread(target=self._heartbeats, args=(job, finished, lost), daemon=True)
            started = time.monotonic()
            with open(output, "wb") as out:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "benchmark.server.scoring_child", str(folder / "task.json"), str(result)],
                    stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                )  # fmt: skip
            beat.start()
            timed_out = False
            try:
                while proc.poll() is None:
                    if lost.is_set() or self.stopping():
                        break
                    if time.monotonic() - started > self.config.queue.max_runtime_s:
                        timed_out = True
                        break
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        proc.wait(_POLL_CHILD_S)
            finally:
                finished.set()
                beat.join()
                _stop_child(proc)
            message = None
            if result.is_file():
                with contextlib.suppress(OSError, ValueError):
                    message = json.loads(result.read_text())
            return self._record(job, message, proc.returncode, lost.is_set(), timed_out,
                                time.monotonic() - started, _tail(output))  # fmt: skip

    def _run_warm(self, job: services.ClaimedJob, task: dict[str, Any]) -> str:
        """:meth:`run_job` through the serving scoring process (the same outcomes and limits)."""
        with tempfile.TemporaryDirectory(prefix=f"graspnet-planar-job{job.job_id}-") as tmp:
            folder = Path(tmp)
            (folder / "task.json").write_text(json.dumps(task))
            result = folder / "result.json"
            child = self._serving_child()
            offset = child.log_size()
            finished, lost = threading.Event(), threading.Event()
            beat = threading.Thread(target=self._heartbeats, args=(job, finished, lost), daemon=True)
            started = time.monotonic()
            timed_out = interrupted = False
            try:
                child.submit(folder / "task.json", result)
                beat.start()
                while not result.is_file() and child.alive():
                    if lost.is_set() or self.stopping():
                        interrupted = True
                        break
                    if time.monotonic() - started > self.config.queue.max_runtime_s:
                        timed_out = interrupted = True
                        break
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        child.proc.wait(_POLL_CHILD_S)
            except OSError:  # the process died before it read the task (a broken pipe)
                pass
            finally:
                finished.set()
                if beat.is_alive():
                    beat.join()
            message = None
            if result.is_file():
                with contextlib.suppress(OSError, ValueError):
                    message = json.loads(result.read_text())
            output = child.log_since(offset)
            if message is None or interrupted:  # stopped, timed out, lost or dead: a fresh process next time
                child.close()
                self._child = None
            else:
                child.jobs_done += 1
            if message is not None and (stats := message.get("ground_truth")):
                log.info("job %d: ground truth of %d scenes loaded, %d reused (scoring process %d holds %s MiB)",
                         job.job_id, stats["loaded"], stats["reused"], child.proc.pid, stats["held_mb"])  # fmt: skip
            exitcode = child.proc.poll()
            return self._record(job, message, exitcode, lost.is_set(), timed_out, time.monotonic() - started,
                                output)  # fmt: skip

    @staticmethod
    def _lease_lost(job: services.ClaimedJob, what: str) -> str:
        """The one place a lost lease is reported (cancelled, or requeued after a missed heartbeat)."""
        log.warning("job %d: the lease was lost (cancelled or taken over); %s", job.job_id, what)
        return "lost"

    def _record(self, job: services.ClaimedJob, message: dict[str, Any] | None, exitcode: int | None, lost: bool,
                timed_out: bool, seconds: float, output: str) -> str:  # fmt: skip
        where = f"worker {self.worker_id} (pid {os.getpid()}, host {socket.gethostname()})"
        generic = f"the scorer failed (attempt {job.attempts} of {job.max_attempts}); the host has been told"
        kind = None if message is None else message.get("kind")
        if kind == "ok":
            ok = services.complete_job(self.sessions, job.job_id, job.lease, message["report"])  # type: ignore[index]
            return "done" if ok else self._lease_lost(job, "its result was not recorded")
        if kind == "invalid":
            assert message is not None
            ok = services.fail_job(self.sessions, job.job_id, job.lease, public_error=message["message"],
                                   host_log=f"{where}: the submission does not validate\n{message['traceback']}",
                                   retryable=False, problems=message["problems"])  # fmt: skip
            return "invalid" if ok else self._lease_lost(job, "its result was not recorded")
        if lost:
            return self._lease_lost(job, "scoring stopped")
        if kind is None and self.stopping():
            services.release_job(self.sessions, job.job_id, job.lease, reason=f"{where} shutting down")
            return "released"
        if kind == "error":
            assert message is not None
            host_log = f"{where}: the scorer raised after {seconds:.1f} s\n{message['traceback']}"
        elif timed_out:
            host_log = f"{where}: scoring ran past max_runtime_s = {self.config.queue.max_runtime_s:g} s; stopped"
            generic = (f"scoring took longer than the limit of {self.config.queue.max_runtime_s:g} s (attempt "
                       f"{job.attempts} of {job.max_attempts}); the host has been told")  # fmt: skip
        else:
            how = f"signal {-exitcode}" if exitcode is not None and exitcode < 0 else f"exit code {exitcode}"
            host_log = f"{where}: the scoring process died ({how}) after {seconds:.1f} s without a result"
        if output.strip():
            host_log += f"\n--- scoring process output (tail)\n{output}"
        ok = services.fail_job(self.sessions, job.job_id, job.lease, public_error=generic, host_log=host_log,
                               retryable=True, config=self.config)  # fmt: skip
        return "retry" if ok else self._lease_lost(job, "its failure was not recorded")


def _default_id() -> str:
    return f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


def run_worker(
    config: ServerConfig,
    *,
    worker_id: str | None = None,
    once: bool = False,
    poll_s: float = 2.0,
    jobs: int = 1,
    until_empty: bool = False,
    parent_pid: int | None = None,
) -> int:
    """Run a scoring worker until stopped (SIGTERM / SIGINT); returns the number of jobs it handled.

    Parameters
    ----------
    config : ServerConfig
    worker_id : str, optional
        Name on the status page; default ``<host>-<pid>-<random>``.
    once : bool
        Handle at most one job, then return.
    poll_s : float
        Seconds between looks at an empty queue.
    jobs : int
        Scenes scored in parallel within one job (processes of the child's pool).
    until_empty : bool
        Return when no job is left to claim (batch scoring, tests).
    parent_pid : int, optional
        Stop (releasing the current job) when this process, our parent, is gone: the inline
        workers of ``serve --workers-inline`` end with the server however it ends.

    Raises
    ------
    SchemaError
        The database is not migrated to this code's schema.
    """
    worker = _Worker(config, worker_id or _default_id(), jobs, parent_pid)
    wid = worker.worker_id
    services.register_worker(worker.sessions, wid, hostname=socket.gethostname(), pid=os.getpid(),
                             evaluator_version=config.evaluator_version)  # fmt: skip
    previous = {}
    if threading.current_thread() is threading.main_thread():

        def on_signal(signum: int, _frame: Any) -> None:
            log.warning("worker %s: signal %d, stopping after releasing the current job", wid, signum)
            worker.stop.set()

        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, on_signal)
    log.info("worker %s started (evaluator version %s)", wid, config.evaluator_version)
    handled = 0
    try:
        while not worker.stopping():
            try:
                services.requeue_stale(worker.sessions, config)
                services.fail_retired_jobs(worker.sessions, config)
                job = services.claim_job(worker.sessions, wid, config)
                if job is None:
                    if once or until_empty:
                        break
                    services.worker_heartbeat(worker.sessions, wid)
                    worker.stop.wait(poll_s if parent_pid is None else min(poll_s, 1.0))
                    continue
                outcome = worker.run_job(job)
            except OperationalError:  # the database is unreachable or locked for long: retry later
                log.exception("worker %s: database error; trying again in %g s", wid, poll_s)
                worker.stop.wait(poll_s)
                continue
            log.info("worker %s: job %d %s", wid, job.job_id, outcome)
            handled += 1
            if once:
                break
    finally:
        worker.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        with contextlib.suppress(Exception):
            services.worker_stopped(worker.sessions, wid)
        worker.engine.dispose()
        log.info("worker %s stopped after %d jobs", wid, handled)
    return handled
