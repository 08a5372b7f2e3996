"""The JSON API on SQLite and on a real PostgreSQL server: upload, queue, scoring, leaderboards, refusals."""

from __future__ import annotations

import csv
import datetime as dt
import hashlib
import io
import os
import stat

import pytest

from .conftest import phase, score_queued


@pytest.fixture
def api(db_url, server_config, bench):
    """(Bench, TestClient) over a fresh migrated database of each back end."""
    from fastapi.testclient import TestClient

    from benchmark.server.app import create_app

    b = bench(
        server_config(
            db_url,
            phases=[
                phase("open", max_per_day=2, max_total=3),
                phase("small", max_total=1),
                phase("closed", end=dt.datetime(2021, 1, 1, tzinfo=dt.UTC)),
            ],
        )
    )
    with TestClient(create_app(b.config)) as client:
        yield b, client


def auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def upload(client, token, path, phase_name="open", **params):
    headers = {**auth(token), "Content-Type": "application/zip"}
    return client.post(
        f"/api/v1/phases/{phase_name}/submissions", content=path.read_bytes(), headers=headers, params=params
    )


@pytest.mark.slow
def test_submit_score_rank_and_export(api, make_submission):
    b, client = api
    alpha, beta = b.team("alpha"), b.team("beta")
    pred_a, pred_b = make_submission(labels=True, n=300), make_submission(seed=2, method="from json")

    r = upload(client, alpha, pred_a, method="net A", paper_url="https://example.org/a.pdf", extra_data="true")
    assert r.status_code == 202, r.text
    a = r.json()
    assert a["status"] == "queued" and a["queue_position"] == 1 and a["team"] == "alpha"
    assert a["method"] == "net A" and a["paper_url"] == "https://example.org/a.pdf" and a["extra_data"] is True
    assert a["sha256"] == hashlib.sha256(pred_a.read_bytes()).hexdigest() and a["size_bytes"] == pred_a.stat().st_size
    stored = b.store.path(a["sha256"])
    assert stored.read_bytes() == pred_a.read_bytes()
    assert not stored.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH)  # immutable
    b_view = upload(client, beta, pred_b).json()
    assert b_view["queue_position"] == 2 and b_view["method"] == "from json"  # submission.json's method

    mine = client.get("/api/v1/submissions", headers=auth(alpha)).json()["submissions"]
    assert [s["id"] for s in mine] == [a["id"]]
    me = client.get("/api/v1/me", headers=auth(alpha)).json()
    assert me["team"] == "alpha" and me["quotas"]["open"]["used_today"] == 1
    assert me["quotas"]["open"]["remaining_today"] == 1
    assert client.get("/api/v1/status").json()["queue"]["length"] == 2

    assert score_queued(b) == 2
    done = client.get(f"/api/v1/submissions/{a['id']}", headers=auth(alpha)).json()
    assert done["status"] == "finished" and done["queue_position"] is None
    assert done["started_at"] and done["finished_at"] >= done["started_at"] >= done["created_at"]
    assert set(done["scores"]) >= {"all/AP", "all/AP0.8", "all/AP0.4"} and done["scores"]["all/AP"] > 10.0
    report = client.get(f"/api/v1/submissions/{a['id']}/report", headers=auth(alpha)).json()
    assert report["results"]["AP"] * 100 == pytest.approx(done["scores"]["all/AP"])
    assert report["submission"]["format"] == "graspnet-6dof" and report["submission"]["camera"] == "realsense"

    board = client.get("/api/v1/phases/open/leaderboard", params={"camera": "realsense"}).json()  # no login
    assert board["hidden"] is False and board["camera"] == "realsense"
    rows = board["rows"]
    assert [(r["rank"], r["team"]) for r in rows] == [(1, "alpha"), (2, "beta")]  # labels beat random grasps
    assert rows[0]["scores"]["all/AP"] == done["scores"]["all/AP"] > rows[1]["scores"]["all/AP"]
    assert rows[0]["extra_data"] is True and rows[0]["paper_url"] == "https://example.org/a.pdf"
    assert client.get("/api/v1/phases/open/leaderboard", params={"camera": "kinect"}).json()["rows"] == []

    text = client.get("/api/v1/phases/open/leaderboard.csv", params={"camera": "realsense"})
    assert text.headers["content-type"].startswith("text/csv")
    table = list(csv.DictReader(io.StringIO(text.text)))
    assert [t["team"] for t in table] == [r["team"] for r in rows]
    assert float(table[0]["all/AP"]) == pytest.approx(rows[0]["scores"]["all/AP"], abs=0.01)


def test_refusals_name_the_reason(api, make_submission):
    b, client = api
    alpha = b.team("alpha")
    good = make_submission()

    assert upload(client, alpha, good, phase_name="nope").status_code == 404
    closed = upload(client, alpha, good, phase_name="closed")
    assert closed.status_code == 409 and "closed" in closed.json()["detail"]
    wrong_type = client.post(
        "/api/v1/phases/open/submissions",
        content=good.read_bytes(),
        headers={**auth(alpha), "Content-Type": "text/plain"},
    )
    assert wrong_type.status_code == 415

    missing = upload(client, alpha, make_submission(drop_views=2))
    assert missing.status_code == 422
    body = missing.json()
    assert len(body["problems"]) == 2 and all("missing" in p["message"] for p in body["problems"])
    assert {p["file"] for p in body["problems"]} == {"scene_0000/realsense/0000.npy", "scene_0000/realsense/0001.npy"}
    nan = upload(client, alpha, make_submission(bad_rows=3)).json()["problems"]
    assert [p["row"] for p in nan] == [0, 1, 2] and all("non-finite" in p["message"] for p in nan)
    bad_url = upload(client, alpha, good, paper_url="javascript:alert(1)")
    assert bad_url.status_code == 422 and bad_url.json()["problems"][0]["file"] == "metadata"
    kinect = upload(client, alpha, make_submission(camera="kinect"))
    assert kinect.status_code == 202 and kinect.json()["camera"] == "kinect"  # the phase takes both cameras
    # nothing refused was stored or counted
    assert client.get("/api/v1/me", headers=auth(alpha)).json()["quotas"]["open"]["used_today"] == 1
    assert len(os.listdir(b.store.root)) == 1 + 1  # one artefact folder + tmp/
    assert not list(b.store.tmp.iterdir())


def test_quota_429_and_cancel_frees_it(api, make_submission):
    b, client = api
    alpha, beta = b.team("alpha"), b.team("beta")
    pred = make_submission()
    ids = [upload(client, alpha, pred).json()["id"] for _ in range(2)]
    assert len(set(ids)) == 2
    refused = upload(client, alpha, pred)
    assert refused.status_code == 429
    body = refused.json()
    assert body["quota"]["used_today"] == 2 and body["quota"]["remaining_today"] == 0
    retry = int(refused.headers["Retry-After"])
    assert 0 < retry <= 86400
    assert dt.datetime.fromisoformat(body["reset_at"]).time() == dt.time(0, 0)
    assert upload(client, beta, pred).status_code == 202  # quotas are per team

    cancelled = client.post(f"/api/v1/submissions/{ids[0]}/cancel", headers=auth(alpha))
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    again = client.post(f"/api/v1/submissions/{ids[0]}/cancel", headers=auth(alpha))
    assert again.status_code == 409
    assert upload(client, alpha, pred).status_code == 202  # a cancelled one does not count
    assert upload(client, alpha, pred).status_code == 429

    # a phase total used up: no reset time, no Retry-After
    assert upload(client, alpha, pred, phase_name="small").status_code == 202
    total = upload(client, alpha, pred, phase_name="small")
    assert total.status_code == 429 and "Retry-After" not in total.headers and total.json()["reset_at"] is None


def test_public_endpoints(api):
    b, client = api
    health = client.get("/healthz")
    assert health.status_code == 200 and health.json()["ok"] is True
    phases = client.get("/api/v1/phases").json()
    assert [p["name"] for p in phases["phases"]] == ["open", "small", "closed"]
    first = phases["phases"][0]
    assert first["open"] is True and first["state"] == "open" and first["scenes"] == [0, 1]
    assert first["upload_limit_bytes"] == phases["upload_limit_bytes"] == 8 * 2**20
    assert phases["phases"][2]["state"] == "closed"
    assert "ground_truth" not in str(phases) and str(b.config.ground_truth) not in health.text + str(phases)
    assert client.get("/api/v1/phases/open/leaderboard", params={"camera": "nope"}).status_code == 404
    assert client.get("/api/v1/phases/nope/leaderboard").status_code == 404
    status = client.get("/api/v1/status").json()
    assert status["queue"]["length"] == 0 and status["workers"] == []
