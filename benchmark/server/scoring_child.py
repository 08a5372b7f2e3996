"""The scoring child process of a worker: ``python -m benchmark.server.scoring_child TASK.json RESULT.json``.

The worker starts one fresh interpreter per job (as multiprocessing's ``spawn`` would, but without
re-importing the caller's ``__main__``), so a crash, a leak or an endless loop in scoring never
touches the worker, and the worker can kill it at any time. The child holds no database
connection: it reads the task, scores, and writes one JSON message (temp file + rename):

- ``{"kind": "ok", "report": {...}}``
- ``{"kind": "invalid", "message": str, "problems": [{"file", "row", "message"}], "traceback": str}``
  (a :class:`~graspnet_planar.errors.SubmissionError`)
- ``{"kind": "error", "traceback": str}`` (anything else)

It applies its own resource limits (no core dumps; ``RLIMIT_AS`` when the task sets
``memory_limit_mb``) and exits when its worker dies (it notices its parent changing).

Warm ground truth (``queue.gt_cache_mb`` > 0): the worker starts the child once with ``--serve``
and hands it one job after another on stdin; the scenes' ground truth (models, SDFs, poses) stays
in the child between jobs (:class:`benchmark.evaluate.GroundTruthCache`, LRU by bytes, reloaded
when the tree's files change). The isolation is the same as one child per job for everything but
memory: a crashed, killed or timed-out child is replaced by a fresh one for the next job, and the
worker replaces it after ``queue.child_max_jobs`` jobs too (a slow leak cannot grow for ever).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from concurrent.futures import Executor, ThreadPoolExecutor
from pathlib import Path
from typing import Any

from graspnet_planar.fileio import write_text_atomic

__all__ = ["main", "score_task", "serve"]

_UPLOAD_NAME = "upload.zip"


def _apply_limits(memory_limit_mb: int) -> None:
    try:
        import resource
    except ImportError:  # not POSIX
        return
    with contextlib.suppress(ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    if memory_limit_mb > 0:
        limit = memory_limit_mb * 2**20
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def _watch_parent(parent: int) -> None:
    """Exit at once when the worker that started this process is gone (its result would be thrown away)."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent:
            os._exit(3)


@contextlib.contextmanager
def _executor(jobs: int) -> Iterator[Executor]:
    if jobs <= 1:  # one scene at a time in this process: no pool of grandchildren to start
        with ThreadPoolExecutor(1) as pool:
            yield pool
    else:
        from graspnet_planar.executors import make_executor

        with make_executor("local", jobs=jobs) as pool:
            yield pool


def score_task(task: dict[str, Any], pool: Executor | None = None) -> dict[str, Any]:
    """Score one task; returns the message (see the module docstring). Never raises.

    ``pool``: the executor of a serving child (kept between tasks); default: one for this task.
    With ``gt_cache_mb`` in the task, scenes' ground truth stays in this process between tasks
    (the message's ``ground_truth`` says how many scenes this task loaded and reused).
    """
    artefact = str(task["artefact"])
    gt_cache_mb = int(task.get("gt_cache_mb", 0))

    def clean(text: object) -> str:  # the participant never sees server paths
        return str(text).replace(artefact, _UPLOAD_NAME)

    try:
        from benchmark.protocol import get_protocol
        from benchmark.score import process_gt_cache, score_submission
        from graspnet_planar.errors import SubmissionError

        gt = process_gt_cache(gt_cache_mb) if gt_cache_mb > 0 else None
        before = (gt.loads, gt.hits) if gt is not None else (0, 0)
        try:
            with contextlib.nullcontext(pool) if pool is not None else _executor(int(task.get("jobs", 1))) as run_on:
                report = score_submission(
                    task["ground_truth"], artefact, camera=task["camera"], scenes=task["scenes"],
                    split=task["split"], protocol=get_protocol(task["protocol"]), executor=run_on,
                    gt_cache_mb=gt_cache_mb,
                )  # fmt: skip
        except SubmissionError as exc:
            problems = [{"file": clean(p.file), "row": p.row, "message": clean(p.message)}
                        for p in getattr(exc, "problems", [])]  # fmt: skip
            return {"kind": "invalid", "message": clean(exc), "problems": problems, "traceback": traceback.format_exc()}
        message: dict[str, Any] = {"kind": "ok", "report": report}
        if gt is not None and int(task.get("jobs", 1)) <= 1:  # a pool's processes keep their own counts
            message["ground_truth"] = {"loaded": gt.loads - before[0], "reused": gt.hits - before[1],
                                       "held_mb": round(gt.nbytes / 2**20, 1)}  # fmt: skip
        return message
    except BaseException:
        return {"kind": "error", "traceback": traceback.format_exc()}


def serve(memory_limit_mb: int, jobs: int) -> int:
    """``scoring_child --serve MEMORY_LIMIT_MB JOBS``: score tasks until stdin closes.

    Each stdin line is a JSON ``[TASK.json, RESULT.json]``; each result is written atomically, so
    the worker waits for the file. The executor (and with it the ground truth kept by
    :func:`benchmark.score.process_gt_cache`) lives as long as this process.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    _apply_limits(memory_limit_mb)
    with _executor(jobs) as pool:
        for line in sys.stdin:
            if not line.strip():
                continue
            task_path, result_path = json.loads(line)
            message = score_task(json.loads(Path(task_path).read_text()), pool)
            write_text_atomic(result_path, json.dumps(message))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``scoring_child TASK.json RESULT.json``: exit 0 when RESULT.json was written
    (``scoring_child --serve MEMORY_LIMIT_MB JOBS``: see :func:`serve`)."""
    args = argv if argv is not None else sys.argv[1:]
    if args and args[0] == "--serve":
        return serve(int(args[1]), int(args[2]))
    task_path, result_path = args[:2]
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the worker, which decides
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    task = json.loads(Path(task_path).read_text())
    _apply_limits(int(task.get("memory_limit_mb", 0)))
    message = score_task(task)
    write_text_atomic(result_path, json.dumps(message))
    return 0


if __name__ == "__main__":
    sys.exit(main())
