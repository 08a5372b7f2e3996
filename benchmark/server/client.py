"""The participant's side of the benchmark server: ``graspnet-planar submit`` and a small Python client.

``graspnet-planar submit PRED --server URL --token T --phase P [--wait]`` checks the submission
locally (structure and rows only: the ground truth stays on the server), zips a folder
deterministically, streams the upload with a progress bar, prints every validation problem when
the server refuses it, and with ``--wait`` follows the job to its scores. Exit status: 0 accepted
(with ``--wait``: scored), 1 refused or failed, 2 usage, authentication or network error, or
``--wait`` timed out.

:class:`BenchmarkClient` is the same conversation for scripts::

    client = BenchmarkClient("http://127.0.0.1:8000", token)
    view = client.submit("pred.zip", "test", method="my net")
    view = client.wait(view["id"], timeout=3600)
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import click

from graspnet_planar.errors import GraspnetPlanarError

__all__ = ["TERMINAL_STATUSES", "BenchmarkClient", "ClientError", "local_problems", "submit"]

#: Submission states that do not change any more.
TERMINAL_STATUSES = ("finished", "failed", "cancelled")
_CHUNK = 256 * 2**10


class ClientError(GraspnetPlanarError):
    """The server refused a request, or could not be reached.

    ``status`` is the HTTP status (None: no answer), ``detail`` its message, ``problems`` the
    validation problems of a 422 (dicts ``file``, ``row``, ``message``), ``body`` the whole JSON answer.
    """

    def __init__(
        self,
        message: str,
        *,
        status: int | None = None,
        problems: list[dict[str, Any]] | None = None,
        body: dict[str, Any] | None = None,
        retry_after: str | None = None,
    ) -> None:
        super().__init__(message)
        self.status, self.detail = status, message
        self.problems = problems or []
        self.body = body or {}
        self.retry_after = retry_after


def _problem_line(p: dict[str, Any]) -> str:
    row = p.get("row")
    return f"{p.get('file')}{'' if row is None else f' row {row}'}: {p.get('message')}"


class BenchmarkClient:
    """HTTP client of the server's JSON API (``/api/v1``).

    Parameters
    ----------
    server : str
        Base URL, e.g. ``http://127.0.0.1:8000``.
    token : str, optional
        API token (``gpp_...``), sent as ``Authorization: Bearer``.
    timeout : float
        Seconds to wait for the server on connect and on each read (not for the whole upload).
    """

    def __init__(self, server: str, token: str | None = None, *, timeout: float = 60.0) -> None:
        import httpx

        self.server = server.rstrip("/")
        headers = {"Accept": "application/json", "User-Agent": "graspnet-planar-submit"}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        self._http = httpx.Client(base_url=self.server, headers=headers, timeout=httpx.Timeout(timeout))

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> BenchmarkClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ plumbing
    def _request(self, method: str, path: str, **kwargs: Any) -> Any:
        import httpx

        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise ClientError(f"{self.server}{path}: {type(exc).__name__}: {exc}") from exc
        try:
            body = response.json()
        except ValueError:
            body = {"detail": response.text[:500]}
        if response.status_code >= 400:
            detail = body.get("detail") if isinstance(body, dict) else None
            if not isinstance(detail, str):
                detail = f"HTTP {response.status_code}: {detail or response.reason_phrase}"
            raise ClientError(
                detail,
                status=response.status_code,
                problems=body.get("problems"),
                body=body,
                retry_after=response.headers.get("Retry-After"),
            )
        return body

    # ------------------------------------------------------------------ API
    def phases(self) -> list[dict[str, Any]]:
        """``GET /api/v1/phases``."""
        return list(self._request("GET", "/api/v1/phases")["phases"])

    def phase(self, name: str) -> dict[str, Any]:
        """One phase of :meth:`phases`; ClientError(status=404) naming the known ones otherwise."""
        phases = self.phases()
        for p in phases:
            if p["name"] == name:
                return p
        raise ClientError(f"unknown phase {name!r}; phases: {', '.join(p['name'] for p in phases)}", status=404)

    def me(self) -> dict[str, Any]:
        """``GET /api/v1/me``: the team and its quotas."""
        return dict(self._request("GET", "/api/v1/me"))

    def submission(self, public_id: str) -> dict[str, Any]:
        """``GET /api/v1/submissions/{id}``."""
        return dict(self._request("GET", f"/api/v1/submissions/{public_id}"))

    def submit(
        self,
        path: str | os.PathLike[str],
        phase: str,
        *,
        method: str | None = None,
        paper_url: str | None = None,
        code_url: str | None = None,
        extra_data: bool = False,
        on_progress: Callable[[int], None] | None = None,
    ) -> dict[str, Any]:
        """Upload a submission .zip (streamed); returns the submission's status (the 202 answer).

        ``on_progress(n)`` is called with the bytes sent since the last call.

        Raises
        ------
        ClientError
            ``status`` 401 (token), 404 (phase), 409 (phase closed), 413 (too large), 422 (``problems``),
            429 (quota; ``retry_after``), or None when the server could not be reached.
        """
        path = Path(path)
        size = path.stat().st_size

        def body() -> Iterator[bytes]:
            with open(path, "rb") as fh:
                while chunk := fh.read(_CHUNK):
                    yield chunk
                    if on_progress:
                        on_progress(len(chunk))

        params = {k: v for k, v in (("method", method), ("paper_url", paper_url), ("code_url", code_url)) if v}
        if extra_data:
            params["extra_data"] = "true"
        headers = {"Content-Type": "application/zip", "Content-Length": str(size)}
        return dict(
            self._request("POST", f"/api/v1/phases/{phase}/submissions", content=body(), params=params, headers=headers)
        )

    def wait(
        self,
        public_id: str,
        *,
        timeout: float = 3600.0,
        poll: float = 5.0,
        on_change: Callable[[dict[str, Any]], None] | None = None,
    ) -> dict[str, Any]:
        """Poll a submission until it is finished, failed or cancelled; returns its last status.

        Raises
        ------
        TimeoutError
            Still queued or running after ``timeout`` seconds.
        """
        deadline, last = time.monotonic() + timeout, None
        delay = min(1.0, poll)
        while True:
            view = self.submission(public_id)
            key = (view.get("status"), view.get("queue_position"), view.get("attempts"))
            if on_change and key != last:
                on_change(view)
            last = key
            if view.get("status") in TERMINAL_STATUSES:
                return view
            if time.monotonic() + delay > deadline:
                raise TimeoutError(f"submission {public_id} is still {view.get('status')} after {timeout:g} s")
            time.sleep(delay)
            delay = min(poll, delay * 1.5)


def local_problems(path: str | os.PathLike[str], *, row_cap: int | None = None) -> list[str]:
    """What can be checked without the ground truth: archive safety, ``submission.json``, every file's
    dtype, shape and rows (against the preset camera intrinsics); missing views are the server's call.

    Returns the problems as lines (empty: nothing found).
    """
    import dataclasses

    from benchmark.submission import LIMITS, Submission, validate
    from graspnet_planar.sources.graspnet import CAMERAS

    limits = dataclasses.replace(LIMITS, row_cap=row_cap) if row_cap else LIMITS
    with Submission.open(path, limits=limits) as submission:
        camera = submission.meta.get("camera")
        if camera not in CAMERAS:
            return [str(p) for p in submission.problems] or [f'submission.json: "camera" is {camera!r}']
        present: dict[int, list[int]] = {}
        for scene, cam, view in submission.files():
            if cam == camera:
                present.setdefault(scene, []).append(view)
        report = validate(submission, scenes=sorted(present), camera=camera, views=present)
        return [str(p) for p in report]


def _print_scores(scores: dict[str, Any]) -> None:
    width = max(len(k) for k in scores)
    click.echo(f"{'metric':<{width}}  value")
    for key in sorted(scores):
        value = scores[key]
        shown = f"{value:8.3f}" if isinstance(value, (int, float)) else str(value)
        click.echo(f"{key:<{width}}  {shown}")


def _print_refusal(exc: ClientError) -> None:
    for p in exc.problems:
        click.echo(_problem_line(p))
    click.echo(f"refused ({exc.status}): {exc.detail}", err=True)
    quota = exc.body.get("quota") if exc.status == 429 else None
    if isinstance(quota, dict):
        click.echo(
            f"quota: {quota.get('used_today')} of {quota.get('max_per_day')} used today (resets "
            f"{quota.get('resets_at')}), {quota.get('used_total')} of {quota.get('max_total')} in total",
            err=True,
        )
    if exc.retry_after:
        click.echo(f"try again in {exc.retry_after} s", err=True)


@click.command("submit")
@click.argument("pred", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--server",
    "server_url",
    envvar="GRASPNET_PLANAR_SERVER",
    required=True,
    help="The server's base URL, e.g. https://bench.example.org (or $GRASPNET_PLANAR_SERVER).",
)
@click.option(
    "--token",
    envvar="GRASPNET_PLANAR_TOKEN",
    required=True,
    show_envvar=True,
    help="Your team's API token ($GRASPNET_PLANAR_TOKEN keeps it out of the shell history).",
)
@click.option("--phase", required=True, help="The phase to submit to (see the server's start page).")
@click.option("--method", default=None, help="Method name shown on the leaderboard (default: submission.json's).")
@click.option("--paper-url", default=None, help="Link to the method's paper.")
@click.option("--code-url", default=None, help="Link to the method's code.")
@click.option("--extra-data", is_flag=True, help="The method was trained with data beyond the benchmark's.")
@click.option("--wait", is_flag=True, help="Follow the job until it is scored and print the scores.")
@click.option("--timeout", type=float, default=3600.0, show_default=True, help="Seconds --wait waits at most.")
@click.option("--poll", type=float, default=5.0, show_default=True, help="Seconds between --wait status checks.")
@click.option("--no-check", is_flag=True, help="Upload without checking the submission locally first.")
def submit(
    pred: Path,
    server_url: str,
    token: str,
    phase: str,
    method: str | None,
    paper_url: str | None,
    code_url: str | None,
    extra_data: bool,
    wait: bool,
    timeout: float,
    poll: float,
    no_check: bool,
) -> None:
    """Submit the prediction folder or .zip PRED to a benchmark server.

    Exit status: 0 accepted (with --wait: scored), 1 refused or failed, 2 usage, token or network
    error, or --wait timed out.
    """
    from tqdm import tqdm

    from benchmark.server.storage import zip_folder

    with BenchmarkClient(server_url, token) as client:
        try:
            info = client.phase(phase)
        except ClientError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        if not no_check:
            try:
                problems = local_problems(pred, row_cap=info.get("row_cap"))
            except GraspnetPlanarError as exc:
                problems = [str(exc)]
            if problems:
                for line in problems:
                    click.echo(line)
                click.echo(
                    f"refused locally: {len(problems)} problem{'s' * (len(problems) != 1)} in {pred} "
                    "(nothing was uploaded; --no-check uploads anyway)",
                    err=True,
                )
                sys.exit(1)
        with tempfile.TemporaryDirectory(prefix="graspnet-planar-submit-") as tmp:
            upload = zip_folder(pred, Path(tmp) / "submission.zip") if pred.is_dir() else pred
            size, limit = upload.stat().st_size, info.get("upload_limit_bytes")
            if limit and size > limit:
                click.echo(
                    f"refused locally: {upload.name} is {size / 2**20:.1f} MiB, over the server's "
                    f"{limit / 2**20:g} MiB upload limit",
                    err=True,
                )
                sys.exit(1)
            bar = tqdm(
                total=size, unit="B", unit_scale=True, unit_divisor=1024, desc="upload", file=sys.stderr, disable=None
            )
            try:
                view = client.submit(
                    upload,
                    phase,
                    method=method,
                    paper_url=paper_url,
                    code_url=code_url,
                    extra_data=extra_data,
                    on_progress=bar.update,
                )
            except ClientError as exc:
                bar.close()
                if exc.status is None or exc.status in (401, 403, 404):
                    click.echo(f"error: {exc}", err=True)
                    sys.exit(2)
                _print_refusal(exc)
                sys.exit(1)
            bar.close()
        public_id = view["id"]
        click.echo(
            f"accepted: submission {public_id} ({view.get('status')}"
            + (f", queue position {view['queue_position']}" if view.get("queue_position") else "")
            + ")"
        )
        click.echo(f"status: {client.server}/submissions/{public_id}")
        if not wait:
            return

        def show(v: dict[str, Any]) -> None:
            where = f", queue position {v['queue_position']}" if v.get("queue_position") else ""
            click.echo(f"{v.get('status')}{where}", err=True)

        try:
            view = client.wait(public_id, timeout=timeout, poll=poll, on_change=show)
        except TimeoutError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        except ClientError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        if view["status"] != "finished":
            for p in view.get("problems") or []:
                click.echo(_problem_line(p))
            click.echo(f"{view['status']}: {view.get('public_error') or 'no reason given'}", err=True)
            sys.exit(1)
        scores = view.get("scores")
        if scores:
            _print_scores(scores)
        else:
            click.echo("scored; the scores are hidden until the host reveals this blind phase")
