"""The server-rendered pages through the TestClient (no JavaScript anywhere): start page, leaderboards,
login, the upload form, submission and status pages, error pages."""

from __future__ import annotations

import re

import pytest

from .conftest import csrf_of, page_login


@pytest.fixture
def site(server_config, bench):
    from fastapi.testclient import TestClient

    from benchmark.server.app import create_app

    b = bench(server_config())
    with TestClient(create_app(b.config)) as client:
        yield b, client


def record_result(b, ap: float) -> None:
    """Finish the next queued job with a report of overall AP ``ap`` (fraction) through the queue's own calls."""
    from benchmark.server import services

    claimed = services.claim_job(b.sessions, "page-test", b.config)
    assert claimed is not None
    report = {"results": {"AP": ap, "AP0.8": ap / 2, "AP0.4": ap / 4}}
    assert services.complete_job(b.sessions, claimed.job_id, claimed.lease, report)


def text_of(html: str, element_id: str) -> str:
    """The text inside the element with this id (tags stripped)."""
    found = re.search(rf'<(\w+)[^>]*\bid="{re.escape(element_id)}"[^>]*>(.*?)</\1>', html, re.S)
    assert found, f"no #{element_id}"
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", found.group(2))).strip()


def test_start_and_phase_pages(site):
    _b, client = site
    index = client.get("/")
    assert index.status_code == 200 and index.headers["content-type"].startswith("text/html")
    assert "<script" not in index.text and '<link rel="stylesheet" href="/static/style.css">' in index.text
    phases = text_of(index.text, "phases")
    assert "Open phase" in phases and "Blind phase" in phases and "closed" in phases
    assert 'href="/phases/open/submit"' in index.text and 'href="/phases/closed/submit"' not in index.text
    assert "graspnet-planar submit" in index.text

    page = client.get("/phases/open").text
    for camera in ("realsense", "kinect"):
        assert f'id="leaderboard-{camera}"' in page
        assert f'href="/api/v1/phases/open/leaderboard.csv?camera={camera}"' in page
        assert "No scored submissions yet." in text_of(page, f"leaderboard-{camera}")
    assert "All AP0.8" in page
    blind = client.get("/phases/blind").text
    assert 'id="hidden-realsense"' in blind and 'id="leaderboard-realsense"' not in blind
    css = client.get("/static/style.css")
    assert css.status_code == 200 and css.headers["content-type"].startswith("text/css")


def test_login_upload_status_cancel_logout(site, make_submission):
    b, client = site
    token = b.team("alpha")
    gate = client.get("/submissions", follow_redirects=False)
    assert gate.status_code == 303 and gate.headers["location"] == "/login?next=/submissions"
    assert client.get("/phases/open/submit", follow_redirects=False).headers["location"].startswith("/login")

    page_login(client, token)
    mine = client.get("/submissions").text
    assert text_of(mine, "viewer") == "alpha" and "No submissions yet." in mine
    form = client.get("/phases/open/submit").text
    assert 'enctype="multipart/form-data"' in form and "5 submissions left today" in text_of(form, "quota")

    pred = make_submission()
    r = client.post(
        "/phases/open/submit",
        data={"csrf": csrf_of(form), "method": "form net", "extra_data": "1", "code_url": "https://example.org/code"},
        files={"file": ("pred.zip", pred.read_bytes(), "application/zip")},
        follow_redirects=False,
    )
    assert r.status_code == 303, r.text
    sub_url = r.headers["location"]
    public_id = sub_url.rsplit("/", 1)[1]
    page = client.get(sub_url).text
    assert text_of(page, "status") == "queued" and text_of(page, "queue-position") == "1"
    facts = text_of(page, "submission")
    assert "form net" in facts and "realsense" in facts and "Submitted" in facts
    api = client.get(f"/api/v1/submissions/{public_id}", headers={"Authorization": f"Bearer {token}"}).json()
    assert api["extra_data"] is True and api["code_url"] == "https://example.org/code"
    assert public_id[:12] in client.get("/submissions").text

    cancel = client.post(f"/submissions/{public_id}/cancel", data={"csrf": csrf_of(page)}, follow_redirects=False)
    assert cancel.status_code == 303
    assert text_of(client.get(sub_url).text, "status") == "cancelled"

    logout = client.post("/logout", data={"csrf": csrf_of(client.get("/logout").text)}, follow_redirects=False)
    assert logout.status_code == 303
    assert client.get("/submissions", follow_redirects=False).status_code == 303
    assert client.get(sub_url, follow_redirects=False).status_code == 303


def test_form_refusals_are_pages(site, make_submission):
    b, client = site
    page_login(client, b.team("alpha"))
    csrf = csrf_of(client.get("/phases/open/submit").text)
    bad = client.post(
        "/phases/open/submit",
        data={"csrf": csrf},
        files={"file": ("bad.zip", make_submission(drop_views=1).read_bytes(), "application/zip")},
    )
    assert bad.status_code == 422
    assert "scene_0000/realsense/0000.npy" in text_of(bad.text, "problems") and 'id="submit-form"' in bad.text
    none = client.post("/phases/open/submit", data={"csrf": csrf})
    assert none.status_code == 422 and "no file" in none.text
    closed = client.post(
        "/phases/closed/submit",
        data={"csrf": csrf},
        files={"file": ("p.zip", make_submission().read_bytes(), "application/zip")},
    )
    assert closed.status_code == 409 and "closed" in text_of(closed.text, "submit-error")
    missing = client.get("/phases/nope")
    assert missing.status_code == 404 and "no phase" in text_of(missing.text, "error-message")
    assert client.get("/submissions/" + "f" * 32).status_code == 404
    assert client.get("/no/such/page").status_code == 404


def test_scored_submission_on_the_pages(site, make_submission):
    from benchmark.server import services

    b, client = site
    alpha, beta, host = b.team("alpha"), b.team("beta"), b.team("organisers", is_host=True)
    headers = {"Content-Type": "application/zip"}
    for token, ap, method in ((alpha, 0.4321, "alpha net"), (beta, 0.5555, "beta net")):
        pred = make_submission(method=method)
        r = client.post(
            "/api/v1/phases/open/submissions",
            content=pred.read_bytes(),
            headers={**headers, "Authorization": f"Bearer {token}"},
        )
        assert r.status_code == 202
        record_result(b, ap)
    baseline = make_submission(method="baseline net")
    with b.sessions() as session:
        team = services.authenticate(session, host)
        services.accept_submission(session, b.config, b.store, team, "open", baseline, is_baseline=True)
    record_result(b, 0.5)

    board = text_of(client.get("/phases/open").text, "leaderboard-realsense")
    assert re.search(
        r"1 beta .*beta net 55\.55 .*– organisers baseline .*baseline net 50\.00 .*2 alpha .*43\.21", board
    )

    page_login(client, alpha)
    mine = client.get("/submissions").text
    sub_id = re.search(r'href="/submissions/([0-9a-f]{32})"', mine).group(1)
    page = client.get(f"/submissions/{sub_id}").text
    assert text_of(page, "status") == "finished" and 'id="queue-position"' not in page
    scores = text_of(page, "scores")
    assert "all/AP 43.21" in scores and "all/AP0.4 10.80" in scores
    assert "Finished" in text_of(page, "submission") and 'id="host-log"' not in page


def test_status_page_lists_queue_and_workers(site, make_submission):
    from benchmark.server import services

    b, client = site
    token = b.team("alpha")
    r = client.post(
        "/api/v1/phases/open/submissions",
        content=make_submission().read_bytes(),
        headers={"Authorization": f"Bearer {token}", "Content-Type": "application/zip"},
    )
    assert r.status_code == 202
    services.register_worker(b.sessions, "gpu-box-1", hostname="gpu-box", pid=4242, evaluator_version="v-test")
    page = client.get("/status").text
    assert text_of(page, "queue-length").startswith("1 submission queued")
    queue = text_of(page, "queue")
    assert "open 1 0" in queue and "blind 0 0" in queue
    workers = text_of(page, "workers")
    assert "idle" in workers and "1 of 1 worker alive, 0 scoring" in text_of(page, "worker-counts")
    assert "gpu-box" not in page and "4242" not in page  # host details are the host's (issue 15, case 6)
    assert "alpha" not in page  # no team names on the public status page
    host = b.team("the-host", is_host=True)
    page_login(client, host)
    assert "gpu-box-1 gpu-box 4242 v-test" in text_of(client.get("/status").text, "workers")
