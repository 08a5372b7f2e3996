"""The benchmark server's web app: a JSON API under ``/api/v1`` and server-rendered pages.

``create_app(config)`` builds a FastAPI application over the config's database (which must be
migrated: :func:`benchmark.server.db.check_schema`) and artefact store. Every rule — who may see
what, quotas, validation, the queue, rankings — lives in :mod:`benchmark.server.services`; this
module only translates HTTP to those calls and back.

API (``Authorization: Bearer <token>``)::

    POST /api/v1/phases/{phase}/submissions   body: the .zip bytes (Content-Type: application/zip),
                                              ?method=&paper_url=&code_url=&extra_data= → 202
    GET  /api/v1/submissions[?phase=]         own submissions
    GET  /api/v1/submissions/{id}             status, queue position, timestamps, scores
    POST /api/v1/submissions/{id}/cancel
    GET  /api/v1/me                           team, quotas per phase
    GET  /api/v1/phases                       phases, windows, limits (public)
    GET  /api/v1/phases/{phase}/leaderboard[.csv]?camera=   (public)
    GET  /api/v1/status                       queue and workers (public)
    GET  /healthz

Errors answer ``{"detail": str}`` with the service error's status; a 422 adds ``problems``
(``file``, ``row``, ``message``), a 429 adds ``quota`` and a ``Retry-After`` header, a 413
``limit_bytes``.

Pages (no JavaScript; one stylesheet): ``/``, ``/phases/{phase}`` (a leaderboard table per camera,
``id="leaderboard-<camera>"``), ``/phases/{phase}/submit`` (upload form), ``/submissions`` and
``/submissions/{id}`` (the team's own; the host sees all), ``/status``, ``/login``, ``/logout``.
The browser session is the team's token in an HttpOnly, SameSite=Strict cookie; every form carries
a CSRF token that must match a second cookie (double submit). Every response has a CSP without
scripts, ``X-Frame-Options: DENY`` and ``nosniff``; templates autoescape.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import secrets
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import anyio.from_thread
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from benchmark.server import db, services
from benchmark.server.auth import constant_time_equal
from benchmark.server.config import PhaseConfig, ServerConfig
from benchmark.server.errors import (
    Conflict,
    Forbidden,
    Invalid,
    NotFound,
    QuotaExceeded,
    ServiceError,
    TooLarge,
    Unauthorized,
)
from benchmark.server.services import PUBLIC_ID_PATTERN
from benchmark.server.storage import ArtefactStore
from graspnet_planar.ranges import format_id_ranges

__all__ = ["API_PREFIX", "SECURITY_HEADERS", "SESSION_COOKIE", "create_app"]

log = logging.getLogger(__name__)

API_PREFIX = "/api/v1"
#: Cookie holding the team's token in a browser (HttpOnly, SameSite=Strict).
SESSION_COOKIE = "gpp_session"
#: Cookie holding the CSRF token that every form must repeat.
CSRF_COOKIE = "gpp_csrf"
_HERE = Path(__file__).resolve().parent
_CSP = (
    "default-src 'none'; style-src 'self'; img-src 'self'; form-action 'self'; frame-ancestors 'none'; base-uri 'none'"
)
#: Headers on every response.
SECURITY_HEADERS = {
    "content-security-policy": _CSP,
    "x-frame-options": "DENY",
    "x-content-type-options": "nosniff",
    "referrer-policy": "no-referrer",
    "cross-origin-opener-policy": "same-origin",
}
_UPLOAD_TYPES = ("application/zip", "application/x-zip-compressed", "application/octet-stream")
_REASONS = {
    400: "Bad request",
    401: "Not logged in",
    403: "Forbidden",
    404: "Not found",
    405: "Method not allowed",
    409: "Conflict",
    411: "Length required",
    413: "Upload too large",
    415: "Unsupported media type",
    422: "Invalid submission",
    429: "Quota used up",
    500: "Server error",
}


# ----------------------------------------------------------------------------- plumbing
class _SecurityHeaders:
    """ASGI middleware adding :data:`SECURITY_HEADERS` (and ``no-store`` on personal pages) to every response."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", []) if k.decode().lower() not in SECURITY_HEADERS]
                headers += [(k.encode(), v.encode()) for k, v in SECURITY_HEADERS.items()]
                if not any(k.lower() == b"cache-control" for k, _ in headers):
                    headers.append((b"cache-control", b"no-store"))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


def _is_api(request: Request) -> bool:
    return request.url.path.startswith(API_PREFIX) or request.url.path == "/healthz"


def _bearer(request: Request) -> str | None:
    header = request.headers.get("authorization")
    if not header:
        return None
    scheme, _, value = header.partition(" ")
    return value.strip() if scheme.lower() == "bearer" and value.strip() else ""


def _check_public_id(public_id: str) -> str:
    if not PUBLIC_ID_PATTERN.match(public_id):
        raise NotFound(f"no submission {public_id!r}")
    return public_id


def _when(value: Any) -> str:
    if value is None or value == "":
        return ""
    if isinstance(value, str):
        try:
            value = datetime.datetime.fromisoformat(value)
        except ValueError:
            return value
    if isinstance(value, datetime.datetime):
        if value.tzinfo is not None:
            value = value.astimezone(datetime.UTC)
        return value.strftime("%Y-%m-%d %H:%M:%S")
    return str(value)


def _score(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, (int, float)):
        return f"{value:.2f}"
    return str(value)


def _duration(seconds: Any) -> str:
    if seconds is None:
        return "–"
    s = float(seconds)
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def _jsonable(value: Any) -> Any:
    if isinstance(value, datetime.datetime):
        return value.isoformat()
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _safe_next(target: str | None) -> str:
    """A local path to go to after login (never another site)."""
    if target and target.startswith("/") and not target.startswith("//") and "\\" not in target:
        return target
    return "/submissions"


class _BodyTooLarge(Exception):
    pass


def _counting(receive: Any, limit: int) -> Any:
    """Wrap an ASGI ``receive`` so that a body past ``limit`` bytes stops the read."""
    seen = 0

    async def wrapped() -> dict[str, Any]:
        nonlocal seen
        message = await receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > limit:
                raise _BodyTooLarge()
        return dict(message)

    return wrapped


# ----------------------------------------------------------------------------- the app
def create_app(config: ServerConfig) -> FastAPI:
    """The web app over ``config``'s database (migrated) and artefact store.

    Raises
    ------
    benchmark.server.db.SchemaError
        The database is not at the revision this code expects (run ``graspnet-planar server migrate``).
    """
    from jinja2 import Environment, FileSystemLoader

    engine = db.make_engine(config.database)
    try:
        db.check_schema(engine, config_path=config.path)
    except BaseException:
        engine.dispose()
        raise
    sessions = db.session_factory(engine)
    store = ArtefactStore(config.artefacts)
    services.fail_retired_jobs(sessions, config)  # jobs of phases the host removed end as failed, with a reason
    store.remove_stale_parts()  # uploads a killed server left in artefacts/tmp/
    limit = config.upload_limit_bytes

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        yield
        engine.dispose()

    app = FastAPI(
        title=config.title,
        version="1",
        docs_url=None,
        redoc_url=None,
        openapi_url=f"{API_PREFIX}/openapi.json",
        lifespan=lifespan,
    )
    app.state.config, app.state.engine, app.state.sessions, app.state.store = config, engine, sessions, store
    app.add_middleware(_SecurityHeaders)
    app.mount("/static", StaticFiles(directory=_HERE / "static"), name="static")

    env = Environment(
        loader=FileSystemLoader(_HERE / "templates"), autoescape=True, trim_blocks=True, lstrip_blocks=True
    )
    env.filters.update(when=_when, score=_score, duration=_duration)

    # ------------------------------------------------------------------ helpers
    def run(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``fn(session, ...)`` in a fresh session (closed afterwards)."""
        with sessions() as session:
            return fn(session, *args, **kwargs)

    async def in_thread(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        return await run_in_threadpool(run, fn, *args, **kwargs)

    def viewer_of(session: Any, token: str | None) -> Any:
        """The team of a token, or None when there is no token or a bad one (public pages)."""
        if not token:
            return None
        try:
            return services.authenticate(session, token)
        except Unauthorized:
            return None

    def phase_info(session: Any, phase: PhaseConfig, now: datetime.datetime) -> dict[str, Any]:
        """services.phase_view plus what the pages and the client show: state, scene ranges, upload cap."""
        view = dict(services.phase_view(session, config, phase, now=now))
        if view["frozen"] and phase.is_open(now):
            state = "frozen"
        else:
            state = "open" if view["open"] else ("upcoming" if now < phase.start else "closed")
        view.update(state=state, scene_ranges=format_id_ranges(list(phase.scenes)), upload_limit_bytes=limit)
        return view

    def render(request: Request, template: str, code: int = 200, *, viewer: Any = None, **context: Any) -> Response:
        csrf = request.cookies.get(CSRF_COOKIE) or secrets.token_urlsafe(24)
        html = env.get_template(template).render(
            bench_title=config.title,
            viewer=viewer,
            csrf=csrf,
            evaluator_version=config.evaluator_version,
            static_url="/static/style.css",
            base_url=str(request.base_url).rstrip("/"),
            path=request.url.path,
            **context,
        )
        response = HTMLResponse(html, status_code=code)
        if request.cookies.get(CSRF_COOKIE) != csrf:
            set_cookie(request, response, CSRF_COOKIE, csrf)
        return response

    def set_cookie(request: Request, response: Response, name: str, value: str) -> None:
        response.set_cookie(
            name, value, httponly=True, samesite="strict", path="/", secure=request.url.scheme == "https"
        )

    async def form_of(request: Request) -> Any:
        """The form of a POST (url-encoded, small); Forbidden unless its CSRF token matches the cookie."""
        try:
            form = await request.form(max_files=0, max_fields=20, max_part_size=64 * 2**10)
        except Exception as exc:  # a malformed body
            raise Forbidden(f"unreadable form ({type(exc).__name__})") from None
        check_csrf(request, form)
        return form

    def check_csrf(request: Request, form: Any) -> None:
        cookie, sent = request.cookies.get(CSRF_COOKIE), form.get("csrf")
        if not cookie or not isinstance(sent, str) or not constant_time_equal(cookie, sent):
            raise Forbidden("the form's CSRF token does not match: reload the page and try again")

    def api_error(exc: ServiceError) -> JSONResponse:
        body: dict[str, Any] = {"detail": str(exc)}
        headers: dict[str, str] = {}
        if isinstance(exc, Invalid):
            body["problems"] = list(exc.problems)
        if isinstance(exc, TooLarge):
            body["limit_bytes"] = exc.limit_bytes
        if isinstance(exc, QuotaExceeded):
            body["quota"] = _jsonable(exc.remaining)
            body["reset_at"] = exc.reset_at.isoformat() if exc.reset_at else None
            if exc.reset_at is not None:
                wait = (exc.reset_at - datetime.datetime.now(datetime.UTC)).total_seconds()
                headers["Retry-After"] = str(max(1, int(wait + 0.999)))
        if isinstance(exc, Unauthorized):
            headers["WWW-Authenticate"] = 'Bearer realm="graspnet-planar"'
        return JSONResponse(body, status_code=exc.status, headers=headers)

    def page_error(request: Request, status: int, message: str, problems: list[Any] | None = None) -> Response:
        viewer = None
        with contextlib.suppress(Exception):
            viewer = run(viewer_of, request.cookies.get(SESSION_COOKIE))
        return render(
            request,
            "error.html",
            status,
            viewer=viewer,
            status_code=status,
            reason=_REASONS.get(status, "Error"),
            message=message,
            problems=problems or [],
        )

    # ------------------------------------------------------------------ errors
    @app.exception_handler(ServiceError)
    async def service_error(request: Request, exc: ServiceError) -> Response:
        if _is_api(request):
            return api_error(exc)
        return await run_in_threadpool(page_error, request, exc.status, str(exc), getattr(exc, "problems", None))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if _is_api(request):
            return JSONResponse({"detail": exc.detail}, status_code=exc.status_code, headers=exc.headers)
        return await run_in_threadpool(page_error, request, exc.status_code, str(exc.detail))

    @app.exception_handler(RequestValidationError)
    async def request_error(request: Request, exc: RequestValidationError) -> Response:
        problems = [
            {"file": ".".join(str(x) for x in e.get("loc", ())), "row": None, "message": e.get("msg", "")}
            for e in exc.errors()
        ]
        if _is_api(request):
            return JSONResponse({"detail": "invalid request", "problems": problems}, status_code=422)
        return await run_in_threadpool(page_error, request, 422, "invalid request", problems)

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> Response:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        if _is_api(request):
            return JSONResponse({"detail": "internal server error (logged for the host)"}, status_code=500)
        return HTMLResponse(
            "<!doctype html><title>500</title><h1>500 Server error</h1><p>Logged for the host.</p>", status_code=500
        )

    # ------------------------------------------------------------------ JSON API
    @app.get("/healthz")
    def healthz() -> dict[str, Any]:
        from sqlalchemy import text

        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        return {"ok": True, "benchmark": config.name, "evaluator_version": config.evaluator_version}

    @app.get(f"{API_PREFIX}/phases")
    def api_phases() -> dict[str, Any]:
        now = datetime.datetime.now(datetime.UTC)
        with sessions() as session:
            phases = [phase_info(session, p, now) for p in config.phases]
        return {
            "benchmark": config.name,
            "title": config.title,
            "evaluator_version": config.evaluator_version,
            "upload_limit_bytes": limit,
            "phases": phases,
        }

    @app.post(f"{API_PREFIX}/phases/{{phase}}/submissions", status_code=202)
    async def api_upload(
        request: Request,
        phase: str,
        method: str | None = None,
        paper_url: str | None = None,
        code_url: str | None = None,
        extra_data: bool = False,
    ) -> Response:
        token = _bearer(request)
        team = await in_thread(services.authenticate, token)
        services.phase_or_404(config, phase)
        length = request.headers.get("content-length")
        if length is not None:
            if not (length.isascii() and length.isdigit()):
                raise ServiceError("bad Content-Length")
            if int(length) > limit:
                raise TooLarge(
                    f"upload of {int(length)} bytes is over the limit of {limit} bytes ({limit / 2**20:g} MiB)",
                    limit_bytes=limit,
                )
        content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if content_type not in _UPLOAD_TYPES:
            return JSONResponse(
                {
                    "detail": f"send the .zip bytes as the body with Content-Type: application/zip "
                    f"(got {content_type or 'none'!r})"
                },
                status_code=415,
            )
        body = request.stream()
        try:
            # accept_submission checks the phase window and the quota before it reads the first chunk
            view = await in_thread(
                _accept,
                config,
                store,
                team,
                phase,
                _pull(body),
                method=method,
                paper_url=paper_url,
                code_url=code_url,
                extra_data=extra_data,
            )
        finally:
            await body.aclose()
        return JSONResponse(_jsonable(view), status_code=202)

    @app.get(f"{API_PREFIX}/submissions")
    def api_submissions(request: Request, phase: str | None = None) -> dict[str, Any]:
        with sessions() as session:
            team = services.authenticate(session, _bearer(request))
            subs = services.list_submissions(session, team, phase)
            if phase is not None and not subs:  # a retired phase's name still lists the team's submissions
                services.phase_or_404(config, phase)
            return {"submissions": [_jsonable(services.submission_view(session, config, s, viewer=team)) for s in subs]}

    @app.get(f"{API_PREFIX}/submissions/{{public_id}}")
    def api_submission(request: Request, public_id: str) -> dict[str, Any]:
        with sessions() as session:
            team = services.authenticate(session, _bearer(request))
            sub = services.get_submission(session, team, _check_public_id(public_id))
            return dict(_jsonable(services.submission_view(session, config, sub, viewer=team)))

    @app.get(f"{API_PREFIX}/submissions/{{public_id}}/report")
    def api_report(request: Request, public_id: str) -> dict[str, Any]:
        with sessions() as session:
            team = services.authenticate(session, _bearer(request))
            sub = services.get_submission(session, team, _check_public_id(public_id))
            return dict(services.submission_report(session, config, sub, viewer=team))

    @app.post(f"{API_PREFIX}/submissions/{{public_id}}/cancel")
    def api_cancel(request: Request, public_id: str) -> dict[str, Any]:
        with sessions() as session:
            team = services.authenticate(session, _bearer(request))
            sub = services.cancel_submission(session, team, _check_public_id(public_id))
            return dict(_jsonable(services.submission_view(session, config, sub, viewer=team)))

    @app.get(f"{API_PREFIX}/me")
    def api_me(request: Request) -> dict[str, Any]:
        with sessions() as session:
            team = services.authenticate(session, _bearer(request))
            return dict(_jsonable(services.me_view(session, config, team)))

    def board(request: Request, phase: str, camera: str | None, token: str | None) -> dict[str, Any]:
        p = services.phase_or_404(config, phase)
        camera = camera or p.cameras[0]
        if camera not in p.cameras:
            raise NotFound(f"phase {phase!r} has no camera {camera!r} (cameras: {', '.join(p.cameras)})")
        with sessions() as session:
            viewer = viewer_of(session, token)
            return dict(_jsonable(services.leaderboard(session, config, phase, camera, viewer=viewer)))

    @app.get(f"{API_PREFIX}/phases/{{phase}}/leaderboard")
    def api_leaderboard(request: Request, phase: str, camera: str | None = None) -> dict[str, Any]:
        return board(request, phase, camera, _bearer(request))

    @app.get(f"{API_PREFIX}/phases/{{phase}}/leaderboard.csv")
    def api_leaderboard_csv(request: Request, phase: str, camera: str | None = None) -> Response:
        data = board(request, phase, camera, _bearer(request))
        text = services.leaderboard_csv(data)
        name = f"{config.name}-{data['phase']}-{data['camera']}-leaderboard.csv"
        return Response(
            text,
            media_type="text/csv; charset=utf-8",
            headers={"Content-Disposition": f'attachment; filename="{name}"'},
        )

    @app.get(f"{API_PREFIX}/status")
    def api_status(request: Request) -> dict[str, Any]:
        """Counts and heartbeat ages for everyone; worker ids, host names and PIDs for the host only."""
        with sessions() as session:
            viewer = viewer_of(session, _bearer(request))
            host = viewer is not None and viewer.privileged
            return dict(_jsonable(services.status(session, config, host=host)))

    # ------------------------------------------------------------------ pages
    def page_viewer(session: Any, request: Request) -> Any:
        return viewer_of(session, request.cookies.get(SESSION_COOKIE))

    def login_redirect(request: Request) -> Response:
        return RedirectResponse(f"/login?next={quote(request.url.path)}", status_code=303)

    @app.get("/", response_class=HTMLResponse)
    def index(request: Request) -> Response:
        now = datetime.datetime.now(datetime.UTC)
        with sessions() as session:
            viewer = page_viewer(session, request)
            phases = [phase_info(session, p, now) for p in config.phases]
        return render(request, "index.html", viewer=viewer, phases=phases)

    @app.get("/phases/{phase}", response_class=HTMLResponse)
    def phase_page(request: Request, phase: str) -> Response:
        p = services.phase_or_404(config, phase)
        now = datetime.datetime.now(datetime.UTC)
        with sessions() as session:
            viewer = page_viewer(session, request)
            boards = [_jsonable(services.leaderboard(session, config, phase, c, viewer=viewer)) for c in p.cameras]
            info = phase_info(session, p, now)
        return render(
            request,
            "phase.html",
            viewer=viewer,
            phase=p,
            state=info["state"],
            boards=boards,
            scene_ranges=info["scene_ranges"],
        )

    @app.get("/phases/{phase}/submit", response_class=HTMLResponse)
    def submit_page(request: Request, phase: str) -> Response:
        p = services.phase_or_404(config, phase)
        with sessions() as session:
            viewer = page_viewer(session, request)
            if viewer is None:
                return login_redirect(request)
            quota = _jsonable(services.quota_status(session, config, viewer, phase))
        return render(
            request,
            "submit.html",
            viewer=viewer,
            phase=p,
            quota=quota,
            limit_mb=config.upload_limit_mb,
            scene_ranges=format_id_ranges(list(p.scenes)),
        )

    @app.post("/phases/{phase}/submit", response_class=HTMLResponse)
    async def submit_form(request: Request, phase: str) -> Response:
        p = services.phase_or_404(config, phase)
        viewer = await in_thread(page_viewer, request)
        if viewer is None:
            raise Unauthorized("log in to submit")
        length = request.headers.get("content-length")
        slack = 64 * 2**10  # the form's other fields and multipart boundaries
        if length is not None and length.isascii() and length.isdigit() and int(length) > limit + slack:
            raise TooLarge(f"upload over the limit of {config.upload_limit_mb} MiB", limit_bytes=limit)
        counted = Request(request.scope, receive=_counting(request.receive, limit + slack))
        try:
            form = await counted.form(max_files=1, max_fields=10, max_part_size=64 * 2**10)
        except _BodyTooLarge:
            raise TooLarge(f"upload over the limit of {config.upload_limit_mb} MiB", limit_bytes=limit) from None
        error: ServiceError | None = None
        try:
            check_csrf(request, form)
            file = form.get("file")
            if file is None or isinstance(file, str) or not getattr(file, "filename", None):
                raise Invalid(
                    "choose a .zip file to upload", [{"file": "form", "row": None, "message": "no file was chosen"}]
                )

            def text(name: str) -> str | None:
                value = form.get(name)
                return value.strip() or None if isinstance(value, str) else None

            await file.seek(0)
            view = await in_thread(
                _accept,
                config,
                store,
                viewer,
                phase,
                file.file,
                method=text("method"),
                paper_url=text("paper_url"),
                code_url=text("code_url"),
                extra_data=form.get("extra_data") in ("1", "on", "true"),
            )
        except (Invalid, QuotaExceeded, Conflict, TooLarge) as exc:
            error = exc
        finally:
            await form.close()
        if error is not None:
            quota = await in_thread(services.quota_status, config, viewer, phase)

            def refused() -> Response:
                return render(
                    request,
                    "submit.html",
                    error.status,
                    viewer=viewer,
                    phase=p,
                    quota=_jsonable(quota),
                    limit_mb=config.upload_limit_mb,
                    scene_ranges=format_id_ranges(list(p.scenes)),
                    message=str(error),
                    problems=getattr(error, "problems", None),
                )

            return await run_in_threadpool(refused)
        return RedirectResponse(f"/submissions/{view['id']}", status_code=303)

    @app.get("/submissions", response_class=HTMLResponse)
    def submissions_page(request: Request) -> Response:
        with sessions() as session:
            viewer = page_viewer(session, request)
            if viewer is None:
                return login_redirect(request)
            subs = [
                _jsonable(services.submission_view(session, config, s, viewer=viewer))
                for s in services.list_submissions(session, viewer)
            ]
            quotas = [
                {"phase": p.name, **_jsonable(services.quota_status(session, config, viewer, p.name))}
                for p in config.phases
                if p.is_open(datetime.datetime.now(datetime.UTC))
            ]
        return render(request, "submissions.html", viewer=viewer, submissions=subs, quotas=quotas)

    @app.get("/submissions/{public_id}", response_class=HTMLResponse)
    def submission_page(request: Request, public_id: str) -> Response:
        with sessions() as session:
            viewer = page_viewer(session, request)
            if viewer is None:
                return login_redirect(request)
            sub = services.get_submission(session, viewer, _check_public_id(public_id))
            view = _jsonable(services.submission_view(session, config, sub, viewer=viewer))
        return render(request, "submission.html", viewer=viewer, sub=view, can_cancel=True)

    @app.post("/submissions/{public_id}/cancel")
    async def cancel_form(request: Request, public_id: str) -> Response:
        await form_of(request)
        viewer = await in_thread(page_viewer, request)
        if viewer is None:
            raise Unauthorized("log in to cancel a submission")
        await in_thread(services.cancel_submission, viewer, _check_public_id(public_id))
        return RedirectResponse(f"/submissions/{public_id}", status_code=303)

    @app.get("/status", response_class=HTMLResponse)
    def status_page(request: Request) -> Response:
        with sessions() as session:
            viewer = page_viewer(session, request)
            host = viewer is not None and viewer.privileged
            status = _jsonable(services.status(session, config, host=host))
        return render(
            request,
            "status.html",
            viewer=viewer,
            status=status,
            host=host,
            phase_names=[p.name for p in config.phases],
            job_timeout_s=config.queue.job_timeout_s,
        )

    @app.get("/host/failures", response_class=HTMLResponse)
    def failures_page(request: Request) -> Response:
        """Jobs that failed for good, with their host logs: the host's (and admin's) only."""
        with sessions() as session:
            viewer = page_viewer(session, request)
            if viewer is None:
                return login_redirect(request)
            if not viewer.privileged:
                raise Forbidden("this page is the host's")
            failed = services.failed_jobs(session, limit=100)
        return render(request, "failures.html", viewer=viewer, failed=failed)

    @app.get("/login", response_class=HTMLResponse)
    def login_page(request: Request, next: str | None = None) -> Response:
        viewer = run(page_viewer, request)
        return render(request, "login.html", viewer=viewer, next=_safe_next(next))

    @app.post("/login", response_class=HTMLResponse)
    async def login(request: Request) -> Response:
        form = await form_of(request)
        token = form.get("token")
        token = token.strip() if isinstance(token, str) else ""
        target = _safe_next(form.get("next") if isinstance(form.get("next"), str) else None)
        team = await in_thread(viewer_of, token)
        if team is None:
            return await run_in_threadpool(
                lambda: render(
                    request, "login.html", 401, next=target, message="That token is not valid (unknown or revoked)."
                )
            )
        response = RedirectResponse(target, status_code=303)
        set_cookie(request, response, SESSION_COOKIE, token)
        log.info("team %s logged in from a browser", team.name)
        return response

    @app.get("/logout", response_class=HTMLResponse)
    def logout_page(request: Request) -> Response:
        viewer = run(page_viewer, request)
        return render(request, "login.html" if viewer is None else "logout.html", viewer=viewer, next="/submissions")

    @app.post("/logout")
    async def logout(request: Request) -> Response:
        await form_of(request)
        response = RedirectResponse("/", status_code=303)
        response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict")
        return response

    return app


# ----------------------------------------------------------------------------- upload helpers
def _pull(body: Any) -> Iterator[bytes]:
    """The chunks of an async body iterator, for a worker thread (each one fetched on the event loop)."""

    async def next_chunk() -> bytes | None:
        try:
            return bytes(await body.__anext__())
        except StopAsyncIteration:
            return None

    while (chunk := anyio.from_thread.run(next_chunk)) is not None:
        if chunk:
            yield chunk


def _accept(
    session: Any, config: ServerConfig, store: ArtefactStore, team: Any, phase: str, upload: Any, **meta: Any
) -> dict[str, Any]:
    sub = services.accept_submission(session, config, store, team, phase, upload, **meta)
    return dict(services.submission_view(session, config, sub, viewer=team))
