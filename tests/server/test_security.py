"""Security cases: tokens, other teams' submissions, path traversal, hostile zips, oversize uploads,
pickled arrays, blind-phase leakage through every endpoint and page, headers, XSS, CSRF."""

from __future__ import annotations

import io
import pickle
import socket
import zipfile
from pathlib import Path

import numpy as np
import pytest

from .conftest import csrf_of, page_login, score_queued


@pytest.fixture
def site(server_config, bench):
    """(Bench, TestClient) on SQLite with the default phases (open, blind, closed) and a 1 MiB upload cap."""
    from fastapi.testclient import TestClient

    from benchmark.server.app import create_app

    b = bench(server_config(server={"upload_limit_mb": 1}))
    with TestClient(create_app(b.config)) as client:
        yield b, client


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def post_zip(client, data: bytes, token: str, phase_name: str = "open"):
    return client.post(
        f"/api/v1/phases/{phase_name}/submissions",
        content=data,
        headers={**bearer(token), "Content-Type": "application/zip"},
    )


def zip_of(entries: dict[str, bytes], *, compression=zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return buf.getvalue()


def members(pred: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(pred) as zf:
        return {n: zf.read(n) for n in zf.namelist()}


def npy(array: np.ndarray, *, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=allow_pickle)
    return buf.getvalue()


def assert_nothing_stored(b) -> None:
    root = b.store.root
    stored = [p for p in root.rglob("*") if p.is_file()] if root.exists() else []
    assert stored == [], stored


# ----------------------------------------------------------------------------- tokens
def test_missing_wrong_and_revoked_tokens(site, make_submission):
    from benchmark.server import services

    b, client = site
    token = b.team("alpha")
    sub = post_zip(client, make_submission().read_bytes(), token).json()["id"]
    calls = [
        ("GET", "/api/v1/submissions"),
        ("GET", f"/api/v1/submissions/{sub}"),
        ("GET", "/api/v1/me"),
        ("GET", f"/api/v1/submissions/{sub}/report"),
        ("POST", f"/api/v1/submissions/{sub}/cancel"),
        ("POST", "/api/v1/phases/open/submissions"),
    ]
    bad = [
        {},
        {"Authorization": "Bearer"},
        {"Authorization": "Bearer gpp_" + "x" * 43},
        {"Authorization": f"Basic {token}"},
        {"Authorization": f"Bearer {token}x"},
        {"Authorization": token},
    ]
    for method, path in calls:
        for headers in bad:
            r = client.request(method, path, headers={**headers, "Content-Type": "application/zip"}, content=b"PK")
            assert r.status_code == 401, (method, path, headers, r.text)
            assert r.headers["www-authenticate"].startswith("Bearer") and token not in r.text
    assert client.get("/api/v1/me", headers=bearer(token)).status_code == 200
    with b.sessions() as session:
        assert services.revoke_tokens(session, services.get_team(session, "alpha")) == 1
    assert client.get("/api/v1/me", headers=bearer(token)).status_code == 401
    # a revoked token cannot log a browser in either
    form = client.get("/login")
    r = client.post("/login", data={"token": token, "csrf": csrf_of(form.text)}, follow_redirects=False)
    assert r.status_code == 401 and "gpp_session" not in r.headers.get("set-cookie", "")


def test_another_teams_submission_is_invisible(site, make_submission):
    b, client = site
    alpha, beta = b.team("alpha"), b.team("beta")
    sub = post_zip(client, make_submission().read_bytes(), alpha).json()["id"]
    unknown = "0" * 32
    for path in (f"/api/v1/submissions/{sub}", f"/api/v1/submissions/{sub}/report"):
        theirs, nothing = (
            client.get(path, headers=bearer(beta)),
            client.get(path.replace(sub, unknown), headers=bearer(beta)),
        )
        assert theirs.status_code == nothing.status_code == 404
        assert theirs.json() == nothing.json()  # indistinguishable from an unknown id
    assert client.post(f"/api/v1/submissions/{sub}/cancel", headers=bearer(beta)).status_code == 404
    assert client.get("/api/v1/submissions", headers=bearer(beta)).json()["submissions"] == []
    assert client.get(f"/api/v1/submissions/{sub}", headers=bearer(alpha)).json()["status"] == "queued"
    page_login(client, beta)
    page = client.get(f"/submissions/{sub}")
    assert page.status_code == 404 and sub not in client.get("/submissions").text
    csrf = csrf_of(client.get("/submissions").text)
    assert client.post(f"/submissions/{sub}/cancel", data={"csrf": csrf}).status_code == 404
    assert client.get(f"/api/v1/submissions/{sub}", headers=bearer(alpha)).json()["status"] == "queued"


def test_path_traversal_in_ids_and_paths(site):
    b, client = site
    token = b.team("alpha")
    secret = b.config.ground_truth
    for path in [
        "/api/v1/submissions/..%2F..%2Fetc%2Fpasswd",
        "/api/v1/submissions/%2e%2e",
        "/api/v1/submissions/../../etc/passwd",
        "/api/v1/phases/..%2F..%2Fetc/leaderboard",
        "/api/v1/phases/%2e%2e/leaderboard.csv",
        "/static/..%2Fapp.py",
        "/static/../app.py",
        "/static/%2e%2e/%2e%2e/pyproject.toml",
        "/phases/..%2Fsecret",
        "/submissions/..%2F..%2Fetc",
        f"/static/{secret}/scenes",
        "/api/v1/submissions/" + "a" * 31 + "/",
    ]:
        for headers in ({}, bearer(token)):
            r = client.get(path, headers=headers)
            assert r.status_code in (401, 404), (path, r.status_code)
            assert "import" not in r.text and "root:" not in r.text and str(secret) not in r.text
    # the upload's own name never reaches storage: artefacts are named by SHA-256
    assert (
        client.post(
            "/api/v1/phases/..%2F..%2Ftmp/submissions",
            content=b"PK",
            headers={**bearer(token), "Content-Type": "application/zip"},
        ).status_code
        == 404
    )


# ----------------------------------------------------------------------------- hostile uploads
def test_zip_slip_absolute_and_symlink_entries(site, make_submission, tmp_path):
    b, client = site
    token = b.team("alpha")
    entries = members(make_submission())
    evil = npy(np.zeros((0, 7), np.float32))
    cases = {"../../evil.npy": evil, "/tmp/abs_evil.npy": evil, "scene_0000/../../evil2.npy": evil}
    for name, data in cases.items():
        r = post_zip(client, zip_of({**entries, name: data}), token)
        assert r.status_code == 422, name
        assert any(name.strip("/") in p["file"] or name in p["message"] for p in r.json()["problems"]), r.json()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
        link = zipfile.ZipInfo("scene_0000/realsense/link.npy")
        link.external_attr = 0o120777 << 16  # a symbolic link
        zf.writestr(link, "/etc/passwd")
    r = post_zip(client, buf.getvalue(), token)
    assert r.status_code == 422 and any("link" in p["message"] for p in r.json()["problems"])
    assert not Path("/tmp/abs_evil.npy").exists() and not (b.store.root.parent / "evil.npy").exists()
    assert_nothing_stored(b)


def test_zip_bomb(site, make_submission):
    b, client = site
    token = b.team("alpha")
    entries = members(make_submission())
    bomb = zip_of({**entries, "scene_0000/realsense/0000.npy": b"\0" * (40 * 2**20)})
    assert len(bomb) < 2**20 // 4  # 40 MiB of zeros in well under the 1 MiB cap
    r = post_zip(client, bomb, token)
    assert r.status_code == 422
    messages = " ".join(p["message"] for p in r.json()["problems"])
    assert "compress" in messages or "large" in messages or "MiB" in messages, messages
    assert_nothing_stored(b)


def test_pickled_arrays_are_never_unpickled(site, make_submission, tmp_path):
    b, client = site
    token = b.team("alpha")
    marker = tmp_path / "unpickled"

    class Exploit:
        def __reduce__(self):
            return (Path.touch, (marker,))

    payload = np.empty(1, dtype=object)
    payload[0] = Exploit()
    pickled = npy(payload, allow_pickle=True)
    assert b"touch" in pickled  # it really is a pickle that would run Path.touch
    entries = members(make_submission())
    r = post_zip(client, zip_of({**entries, "scene_0000/realsense/0000.npy": pickled}), token)
    assert r.status_code == 422
    assert any("pickle" in p["message"] or "object" in p["message"] for p in r.json()["problems"]), r.json()
    raw = zip_of({**entries, "scene_0000/realsense/0001.npy": pickle.dumps(Exploit())})
    assert post_zip(client, raw, token).status_code == 422
    assert not marker.exists()
    assert_nothing_stored(b)


def test_oversize_uploads_413(site):
    b, client = site
    token = b.team("alpha")
    limit = b.config.upload_limit_bytes
    declared = post_zip(client, b"PK" + b"\0" * (limit + 1), token)
    assert declared.status_code == 413 and declared.json()["limit_bytes"] == limit

    def chunks():  # no Content-Length: the cap is enforced while streaming
        for _ in range(3):
            yield b"\0" * (limit // 2 + 1)

    streamed = client.post(
        "/api/v1/phases/open/submissions",
        content=chunks(),
        headers={**bearer(token), "Content-Type": "application/zip"},
    )
    assert streamed.status_code == 413
    assert_nothing_stored(b)
    # the form upload has the same cap
    page_login(client, token)
    csrf = csrf_of(client.get("/phases/open/submit").text)
    form = client.post(
        "/phases/open/submit",
        data={"csrf": csrf},
        files={"file": ("big.zip", b"\0" * (limit + 2**17), "application/zip")},
    )
    assert form.status_code == 413
    assert_nothing_stored(b)


def test_413_before_the_body_is_sent(live_server, server_config, bench):
    """On a real socket: a huge Content-Length is refused from the headers alone, and a chunked
    upload is cut off once it passes the cap, long before the client is done sending."""
    config_path = server_config(server={"upload_limit_mb": 1})
    token = bench(config_path).team("alpha")
    server = live_server(config_path)
    host, port = server.url.removeprefix("http://").split(":")

    def request_head(extra: str) -> bytes:
        return (
            f"POST /api/v1/phases/open/submissions HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {token}\r\n"
            f"Content-Type: application/zip\r\n{extra}\r\n"
        ).encode()

    with socket.create_connection((host, int(port)), timeout=30) as s:
        s.sendall(request_head(f"Content-Length: {50 * 2**30}\r\n") + b"PK\3\4")
        head = s.recv(65536).decode(errors="replace")
    assert head.startswith("HTTP/1.1 413"), head[:200]

    sent, chunk = 0, b"\0" * 2**16
    with socket.create_connection((host, int(port)), timeout=30) as s:
        s.sendall(request_head("Transfer-Encoding: chunked\r\n"))
        s.settimeout(0.0)
        answer = b""
        while sent < 256 * 2**20:
            try:
                answer += s.recv(65536)
            except BlockingIOError:
                pass
            if answer:
                break
            try:
                s.send(b"%x\r\n" % len(chunk) + chunk + b"\r\n")
                sent += len(chunk)
            except BlockingIOError:
                pass
            except (BrokenPipeError, ConnectionResetError):
                break
        s.settimeout(30)
        while b"\r\n" not in answer:
            answer += s.recv(65536)
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
    assert sent < 64 * 2**20  # refused after about the 1 MiB cap, not after the 256 MiB the client had


# ----------------------------------------------------------------------------- blind phases
@pytest.mark.slow
def test_blind_phase_scores_leak_nowhere_until_revealed(site, make_submission):
    from benchmark.server import services

    b, client = site
    alpha, beta, host = b.team("alpha"), b.team("beta"), b.team("the-host", is_host=True)
    pred = make_submission(labels=True, n=300, method="blind-method")
    sub = post_zip(client, pred.read_bytes(), alpha, "blind").json()["id"]
    assert score_queued(b) == 1
    host_view = client.get(f"/api/v1/submissions/{sub}", headers=bearer(host)).json()
    assert host_view["status"] == "finished" and host_view["scores"]["all/AP"] > 10
    secrets = {f"{v:.2f}" for v in host_view["scores"].values()} | {repr(v) for v in host_view["scores"].values()}
    secrets -= {"0.00", "100.00"}
    assert secrets

    def texts(token: str | None) -> dict[str, str]:
        h = bearer(token) if token else {}
        out = {}
        for path in [
            "/api/v1/phases/blind/leaderboard?camera=realsense",
            "/api/v1/phases/blind/leaderboard?camera=kinect",
            "/api/v1/phases/blind/leaderboard.csv?camera=realsense",
            "/api/v1/phases",
            "/api/v1/status",
            f"/api/v1/submissions/{sub}",
            "/api/v1/submissions",
            "/api/v1/submissions?phase=blind",
            f"/api/v1/submissions/{sub}/report",
            "/api/v1/me",
            "/healthz",
        ]:
            out[path] = client.get(path, headers=h).text
        client.cookies.clear()
        if token:
            page_login(client, token)
        for path in ["/", "/phases/blind", "/status", f"/submissions/{sub}", "/submissions", "/phases/blind/submit"]:
            out["page " + path] = client.get(path).text
        client.cookies.clear()
        return out

    for who in (None, alpha, beta):
        for path, text in texts(who).items():
            leaked = [s for s in secrets if s in text]
            assert not leaked, (who == alpha, path, leaked)
            assert "blind-method" not in text or who == alpha, path  # the row is not listed either
    own = client.get(f"/api/v1/submissions/{sub}", headers=bearer(alpha)).json()
    assert own["status"] == "finished" and own["scores"] is None and own["scores_hidden"] is True
    assert "host_log" not in own
    board = client.get("/api/v1/phases/blind/leaderboard?camera=realsense").json()
    assert board["hidden"] is True and board["rows"] == []
    assert client.get(f"/api/v1/submissions/{sub}/report", headers=bearer(alpha)).status_code == 404
    host_board = client.get("/api/v1/phases/blind/leaderboard?camera=realsense", headers=bearer(host)).json()
    assert [r["team"] for r in host_board["rows"]] == ["alpha"]

    with b.sessions() as session:
        services.reveal_phase(session, b.config, "blind")
    board = client.get("/api/v1/phases/blind/leaderboard?camera=realsense").json()
    assert board["hidden"] is False and [r["team"] for r in board["rows"]] == ["alpha"]
    assert client.get(f"/api/v1/submissions/{sub}", headers=bearer(alpha)).json()["scores"] == host_view["scores"]
    page = client.get("/phases/blind").text
    assert f"{host_view['scores']['all/AP']:.2f}" in page and 'id="leaderboard-realsense"' in page


# ----------------------------------------------------------------------------- browser-facing hardening
def test_headers_escaping_csrf_cookies_and_redirects(site, make_submission):
    b, client = site
    token = b.team("alpha")
    for path in ["/", "/phases/open", "/status", "/login", "/api/v1/phases", "/healthz", "/nope", "/static/style.css"]:
        r = client.get(path)
        csp = r.headers["content-security-policy"]
        assert "script-src" not in csp and "default-src 'none'" in csp and "frame-ancestors 'none'" in csp, path
        assert r.headers["x-frame-options"] == "DENY" and r.headers["x-content-type-options"] == "nosniff", path
    page = client.get("/").text
    assert "<script" not in page and " on" + "click" not in page

    # CSRF: a form post without the token (or with another) is refused
    assert client.post("/login", data={"token": token}).status_code == 403
    client.get("/login")
    assert client.post("/login", data={"token": token, "csrf": "forged"}).status_code == 403
    assert "gpp_session" not in client.cookies

    # the session cookie is HttpOnly and SameSite=Strict; "next" never leaves the site
    form = client.get("/login")
    r = client.post(
        "/login", data={"token": token, "csrf": csrf_of(form.text), "next": "//evil.example/x"}, follow_redirects=False
    )
    assert r.status_code == 303 and r.headers["location"] == "/submissions"
    cookie = next(c for c in r.headers.get_list("set-cookie") if c.startswith("gpp_session="))
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
    assert client.post("/logout", data={}).status_code == 403  # logout needs the CSRF token too

    # participant text is escaped on every page
    xss = '<script>alert("x")</script><img src=x onerror=alert(1)>'
    sub = post_zip(client, make_submission(method=xss).read_bytes(), token).json()["id"]
    html = client.get(f"/submissions/{sub}").text
    assert xss not in html and "&lt;script&gt;" in html
    listing = client.get("/submissions").text
    assert xss not in listing
    api = client.get(f"/api/v1/submissions/{sub}", headers=bearer(token))
    assert api.headers["content-type"] == "application/json" and api.json()["method"] == xss


def test_csv_export_defuses_formulas(site, make_submission):
    from benchmark.server import services

    b, client = site
    token = b.team("alpha")
    sub = post_zip(client, make_submission(method='=HYPERLINK("http://evil.example","x")').read_bytes(), token)
    assert sub.status_code == 202
    # a result recorded through the queue without running the scorer: the CSV rule is what is tested here
    claimed = services.claim_job(b.sessions, "csv-test", b.config)
    assert claimed is not None
    assert services.complete_job(
        b.sessions, claimed.job_id, claimed.lease, {"results": {"AP": 0.5, "AP0.8": 0.4, "AP0.4": 0.3}}
    )
    text = client.get("/api/v1/phases/open/leaderboard.csv?camera=realsense").text
    assert "'=HYPERLINK" in text and "\n=HYPERLINK" not in text and ",=HYPERLINK" not in text
