"""The executor seam's workers end with the command that started them, however it dies (issue 15,
case 9): each test starts a real command in its own session, waits until its workers run, SIGKILLs
the command and then finds no process of that session left."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest


def session_processes(sid: int) -> list[tuple[int, str]]:
    """Live (non-zombie) processes whose session id is ``sid``: (pid, command line)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        state, session = fields[0], int(fields[3])
        if session == sid and state not in ("Z", "X"):
            out.append((int(entry), cmdline.strip()))
    return out


def wait_until(predicate, what: str, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def kill_and_check(args: list[str], workers: int, *, cwd: Path, started_s: float = 180.0) -> None:
    """Run ``args`` in a new session, SIGKILL it once ``workers`` more processes of its session run, and
    check that every process of the session is gone soon after."""
    log = cwd / "command.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(args, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})  # fmt: skip
    sid = proc.pid
    try:
        wait_until(lambda: proc.poll() is None and len(session_processes(sid)) >= 1 + workers,
                   f"{workers} worker processes of {args[2:5]}", started_s)  # fmt: skip
        assert proc.poll() is None, f"the command ended before it was killed:\n{log.read_text()[-3000:]}"
        os.kill(proc.pid, signal.SIGKILL)  # what an OOM killer or a cluster scheduler does
        proc.wait(10)
        with contextlib.suppress(AssertionError):  # the pidfd watchdog reacts at once; allow a slow machine
            wait_until(lambda: not session_processes(sid), "no process left", 20.0)
        left = session_processes(sid)
        assert left == [], f"orphans of the killed command: {left}"
    finally:
        for pid, _ in session_processes(sid):  # never leave anything behind, even when the test fails
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


_SEAM = textwrap.dedent("""
    import sys, time
    from graspnet_planar.executors import make_executor
    with make_executor(sys.argv[1], jobs=2) as pool:
        futures = [pool.submit(time.sleep, 600) for _ in range(4)]
        for f in futures:
            f.result()
""")


@pytest.mark.parametrize("kind", ["local", "dask"])
def test_case9_killed_command_leaves_no_executor_workers(kind, tmp_path) -> None:
    """The seam itself: a process holding a pool (or a LocalCluster) of 2 busy workers, SIGKILLed."""
    if kind == "dask":
        pytest.importorskip("dask.distributed")
    kill_and_check([sys.executable, "-c", _SEAM, kind], 2, cwd=tmp_path)


@pytest.mark.slow
def test_case9_killed_synth_leaves_no_workers(tmp_path) -> None:
    """``graspnet-planar synth -j 2`` (the command of the issue's report is ``build -j 2``; synth needs
    no input tree and runs long enough to be killed mid-way)."""
    args = [sys.executable, "-c", "from graspnet_planar.cli import main; main()", "synth", str(tmp_path / "out"),
            "--scenes", "0-3", "--views", "64", "-j", "2"]  # fmt: skip
    kill_and_check(args, 2, cwd=tmp_path)


def _worker_environ() -> dict[str, str | None]:
    return {key: os.environ.get(key) for key in ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS")}


def test_local_dask_workers_keep_glibcs_malloc_defaults() -> None:
    """Dask's nannies set MALLOC_TRIM_THRESHOLD_=65536, which freezes glibc's mmap threshold: every
    array over 128 KiB becomes an mmap/munmap pair (scoring spent as long in the kernel as in
    Python). Our LocalCluster's workers go without it, and keep Dask's single-threaded BLAS."""
    pytest.importorskip("dask.distributed")
    from graspnet_planar.executors import make_executor

    with make_executor("dask", jobs=1) as executor:
        environ = executor.submit(_worker_environ).result(timeout=120)
    assert environ["MALLOC_TRIM_THRESHOLD_"] is None
    assert environ["OMP_NUM_THREADS"] == "1"
