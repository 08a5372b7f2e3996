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

__all__ = ["main", "score_task"]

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


def score_task(task: dict[str, Any]) -> dict[str, Any]:
    """Score one task; returns the message (see the module docstring). Never raises."""
    artefact = str(task["artefact"])

    def clean(text: object) -> str:  # the participant never sees server paths
        return str(text).replace(artefact, _UPLOAD_NAME)

    try:
        from benchmark.protocol import get_protocol
        from benchmark.score import score_submission
        from graspnet_planar.errors import SubmissionError

        try:
            with _executor(int(task.get("jobs", 1))) as pool:
                report = score_submission(
                    task["ground_truth"], artefact, camera=task["camera"], scenes=task["scenes"],
                    split=task["split"], protocol=get_protocol(task["protocol"]), executor=pool,
                )  # fmt: skip
        except SubmissionError as exc:
            problems = [{"file": clean(p.file), "row": p.row, "message": clean(p.message)}
                        for p in getattr(exc, "problems", [])]  # fmt: skip
            return {"kind": "invalid", "message": clean(exc), "problems": problems, "traceback": traceback.format_exc()}
        return {"kind": "ok", "report": report}
    except BaseException:
        return {"kind": "error", "traceback": traceback.format_exc()}


def main(argv: list[str] | None = None) -> int:
    """``scoring_child TASK.json RESULT.json``: exit 0 when RESULT.json was written."""
    task_path, result_path = (argv if argv is not None else sys.argv[1:])[:2]
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the worker, which decides
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    task = json.loads(Path(task_path).read_text())
    _apply_limits(int(task.get("memory_limit_mb", 0)))
    message = score_task(task)
    write_text_atomic(result_path, json.dumps(message))
    return 0


if __name__ == "__main__":
    sys.exit(main())
