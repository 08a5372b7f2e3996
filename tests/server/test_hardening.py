"""Issue 15's hardening cases, one test (or a few) per case, each named after it: what a hostile
participant, a changing host and a killed job broke."""

from __future__ import annotations

import pytest
from sqlalchemy import select

from benchmark.server import services
from benchmark.server.db import Job, Submission

from .conftest import page_login, phase


def auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def upload(client, token, path, phase_name="open", **params):
    headers = {**auth(token), "Content-Type": "application/zip"}
    return client.post(
        f"/api/v1/phases/{phase_name}/submissions", content=path.read_bytes(), headers=headers, params=params
    )


def app_client(config):
    from fastapi.testclient import TestClient

    from benchmark.server.app import create_app

    return TestClient(create_app(config))


def without_phase(config, name: str):
    """The same benchmark after the host removed phase ``name`` from its TOML."""
    return config.with_changes(phases=tuple(p for p in config.phases if p.name != name))


# ----------------------------------------------------------------------------- case 1: retired phase
def test_case1_retired_phase_stays_listed_and_its_jobs_fail_with_a_reason(db_url, server_config, bench,
                                                                           make_submission):  # fmt: skip
    from benchmark.server.worker import run_worker

    b = bench(server_config(db_url, phases=[phase("open", scenes=[0]), phase("quota", scenes=[0])]))
    token = b.team("alpha")
    host = b.team("host", is_host=True)
    with app_client(b.config) as client:
        retired = upload(client, token, make_submission(scenes=(0,)), "quota")
        assert retired.status_code == 202, retired.text
        kept = upload(client, token, make_submission(scenes=(0,), seed=1), "open")
        assert kept.status_code == 202, kept.text
    retired_id, kept_id = retired.json()["id"], kept.json()["id"]

    new = without_phase(b.config, "quota")  # the host restarts with a config that no longer has 'quota'
    # a worker on the new config scores what it can and never dies on the retired phase's job
    assert run_worker(new, worker_id="w-new", until_empty=True, poll_s=0.1) == 1
    with b.sessions() as s:
        job = s.scalars(select(Job).join(Submission).where(Submission.public_id == retired_id)).one()
        assert job.status == "failed" and "retired" in job.public_error

    with app_client(new) as client:
        listed = client.get("/api/v1/submissions", headers=auth(token))
        assert listed.status_code == 200, listed.text
        views = {v["id"]: v for v in listed.json()["submissions"]}
        assert set(views) == {retired_id, kept_id}
        gone = views[retired_id]
        assert gone["phase_retired"] is True and gone["status"] == "failed"
        assert "phase 'quota' was retired by the host" in gone["public_error"]
        assert gone["scores"] is None
        assert views[kept_id]["phase_retired"] is False and views[kept_id]["status"] == "finished"
        by_phase = client.get("/api/v1/submissions", params={"phase": "quota"}, headers=auth(token))
        assert by_phase.status_code == 200 and [v["id"] for v in by_phase.json()["submissions"]] == [retired_id]
        one = client.get(f"/api/v1/submissions/{retired_id}", headers=auth(token))
        assert one.status_code == 200 and one.json()["phase_retired"] is True
        assert client.get(f"/api/v1/submissions/{retired_id}/report", headers=auth(token)).status_code == 404
        assert client.get(f"/api/v1/submissions/{retired_id}", headers=auth(host)).json()["phase_retired"] is True
        page_login(client, token)
        page = client.get("/submissions")
        assert page.status_code == 200 and "phase retired" in page.text and retired_id[:12] in page.text
        detail = client.get(f"/submissions/{retired_id}")
        assert detail.status_code == 200 and "phase retired" in detail.text and "was retired by the host" in detail.text
    # a re-run of everything skips the retired phase's submission
    with b.sessions() as s:
        assert services.rerun(s, new, evaluator_version="next") == 1


def test_case1_running_job_of_a_retired_phase_fails_at_server_start(db_url, server_config, bench, make_submission):
    b = bench(server_config(db_url, phases=[phase("open", scenes=[0]), phase("quota", scenes=[0])]))
    token = b.team("alpha")
    with app_client(b.config) as client:
        sub = upload(client, token, make_submission(scenes=(0,)), "quota").json()["id"]
    claimed = services.claim_job(b.sessions, "old-worker", b.config)  # a worker on the old config holds it
    assert claimed is not None and claimed.phase == "quota"
    with app_client(without_phase(b.config, "quota")) as client:  # the server restarts without the phase
        view = client.get(f"/api/v1/submissions/{sub}", headers=auth(token)).json()
    assert view["status"] == "failed" and "retired" in view["public_error"]
    assert services.heartbeat(b.sessions, claimed.job_id, claimed.lease) is False  # the old worker lost it
    assert services.claim_job(b.sessions, "new-worker", b.config) is None  # and nothing is requeued





# ----------------------------------------------------------------------------- case 3: scene sets
def test_case3_derived_evaluator_version_follows_the_scene_list():
    from benchmark.server.config import derived_evaluator_version

    two = derived_evaluator_version(["graspnet-1billion-v1"], [(0, 1)])
    assert derived_evaluator_version(["graspnet-1billion-v1"], [(1, 0)]) == two  # a set, not a list
    assert derived_evaluator_version(["graspnet-1billion-v1"], [(0,)]) != two
    assert derived_evaluator_version(["graspnet-planar-v1"], [(0, 1)]) != two


def test_case3_leaderboard_never_ranks_results_over_different_scene_sets(server_config, bench, make_submission):
    from .conftest import score_queued

    pinned = {"evaluator_version": "pinned-by-host"}  # the host pins the version: the scene check still holds
    b = bench(server_config(phases=[phase("open", cameras=["realsense"])], server=pinned))
    old_team, new_team = b.team("two-scenes"), b.team("one-scene")
    with app_client(b.config) as client:
        assert upload(client, old_team, make_submission(labels=True, n=300), method="old").status_code == 202
    assert score_queued(b) == 1
    # the host narrows the phase to scene 0 and restarts, keeping the evaluator version
    narrow = bench(server_config(b.config.database, phases=[phase("open", cameras=["realsense"], scenes=[0])],
                                 server={**pinned, "artefacts": str(b.config.artefacts)}))  # fmt: skip
    with app_client(narrow.config) as client:
        board = client.get("/api/v1/phases/open/leaderboard").json()
        assert board["rows"] == [] and board["not_comparable"] == 1
        shuffled = make_submission(scenes=(0,), labels=True, n=300, seed=5)  # a worse score on one scene
        assert upload(client, new_team, shuffled, method="new").status_code == 202
    assert score_queued(narrow) == 1
    with app_client(narrow.config) as client:
        board = client.get("/api/v1/phases/open/leaderboard").json()
        assert [(r["team"], r["rank"]) for r in board["rows"]] == [("one-scene", 1)]
        assert board["not_comparable"] == 1
        page = client.get("/phases/open")
        assert "1 result" in page.text and "not ranked" in page.text
        mine = client.get("/api/v1/submissions", headers=auth(old_team)).json()["submissions"][0]
        assert mine["scores_comparable"] is False


# ----------------------------------------------------------------------------- case 5: stale .part files
def test_case5_stale_part_files_are_removed_at_start_up(server_config, make_submission):
    import os
    import signal
    import socket
    import time

    from .conftest import start_live_server

    config = server_config(phases=[phase("open")])
    tmp = config.parent / "artefacts" / "tmp"
    server = start_live_server(config)
    try:
        host, port = server.url.removeprefix("http://").split(":")
        data = make_submission().read_bytes()
        total = 4 * 2**20  # announced; only the start is sent, then the server is killed mid-upload
        with socket.create_connection((host, int(port))) as sock:
            token = _token_for(config)
            sock.sendall((f"POST /api/v1/phases/open/submissions HTTP/1.1\r\nHost: {host}\r\n"
                          f"Authorization: Bearer {token}\r\nContent-Type: application/zip\r\n"
                          f"Content-Length: {total}\r\n\r\n").encode() + data[: 2**16])  # fmt: skip
            deadline = time.monotonic() + 60
            while not list(tmp.glob("*.part")) and time.monotonic() < deadline:
                sock.sendall(b"\0" * 2**16)
                time.sleep(0.05)
            assert list(tmp.glob("*.part")), "the upload never reached artefacts/tmp/"
            os.killpg(server.process.pid, signal.SIGKILL)
            server.process.wait(30)
    finally:
        server.stop()
    left = list(tmp.glob("*.part"))
    assert len(left) == 1  # what a killed server leaves
    again = start_live_server(config)
    try:
        assert list(tmp.glob("*.part")) == []
    finally:
        again.stop()


def _token_for(config_path) -> str:
    from .conftest import new_team

    return new_team(config_path, "uploader")


def test_case5_start_up_keeps_the_part_file_of_a_live_upload(tmp_path):
    from benchmark.server.storage import ArtefactStore

    store = ArtefactStore(tmp_path / "artefacts")
    live = store.begin(2**20)
    live.write(b"PK partial")
    live.finish()  # written and closed, still being validated: its lock holds
    stale = store.tmp / "upload-dead.part"  # a file no process holds (its uploader was killed)
    stale.write_bytes(b"left over")
    assert store.remove_stale_parts() == 1
    assert live.path.is_file() and not stale.exists()
    live.commit()
    assert store.exists(live.sha256) and list(store.tmp.glob("*.part")) == []


# ----------------------------------------------------------------------------- case 4: metadata strings
@pytest.fixture
def site(server_config, bench):
    b = bench(server_config(phases=[phase("open")]))
    with app_client(b.config) as client:
        yield b, client


def test_case4_method_in_submission_json_is_length_limited(site, make_submission):
    b, client = site
    token = b.team("alpha")
    refused = upload(client, token, make_submission(method="x" * 30_000))
    assert refused.status_code == 422, refused.text
    assert [(p["file"], p["message"]) for p in refused.json()["problems"]] == [
        ("submission.json", "method must be a string of at most 200 characters (got 30,000)")
    ]
    assert upload(client, token, make_submission(method="y" * 200)).status_code == 202
    assert upload(client, token, make_submission(), method="z" * 201).status_code == 422


def test_case4_bidirectional_controls_are_stripped_from_metadata(site, make_submission):
    b, client = site
    token = b.team("alpha")
    sneaky = "\u202eten\u202c net\u2066\u2069\u200e\u200f\u061c"
    from_json = upload(client, token, make_submission(method=sneaky, seed=1))
    assert from_json.status_code == 202 and from_json.json()["method"] == "ten net"
    from_query = upload(client, token, make_submission(seed=2), method="\u2067evil\u2069 \u202dnet")
    assert from_query.status_code == 202 and from_query.json()["method"] == "evil net"
    with b.sessions() as s:
        methods = {m for (m,) in s.execute(select(Submission.method))}
    assert methods == {"ten net", "evil net"}


# ----------------------------------------------------------------------------- case 7: long problem lists
def test_case7_a_zip_with_thousands_of_extra_files_gets_a_short_counted_answer(site, make_submission):
    import io
    import zipfile

    b, client = site
    token = b.team("alpha")
    buf = io.BytesIO()
    with zipfile.ZipFile(make_submission()) as src, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as out:
        for name in src.namelist():
            out.writestr(name, src.read(name))
        for i in range(4500):
            out.writestr(f"extra/file{i:04d}.txt", b"")
    refused = client.post("/api/v1/phases/open/submissions", content=buf.getvalue(),
                          headers={**auth(token), "Content-Type": "application/zip"})  # fmt: skip
    assert refused.status_code == 422
    body = refused.json()
    assert body["detail"].startswith("the submission has 4,500 problems")
    problems = body["problems"]
    assert len(problems) == 11 and len(refused.content) < 5_000
    assert [p["file"] for p in problems[:10]] == [f"extra/file{i:04d}.txt" for i in range(10)]
    assert problems[10]["message"].startswith("4,490 more files with the problem 'unexpected file")


def test_case7_cap_problems_keeps_order_and_counts_everything():
    many = [{"file": f"f{i}", "row": None, "message": f"m{i % 3}"} for i in range(60)]
    capped = services.cap_problems(many, per_message=2, total=5)
    assert [p["file"] for p in capped[:5]] == ["f0", "f1", "f2", "f3", "f4"]
    assert capped[-1]["message"] == "4 more problems (the first 5 are listed)"  # 6 kept + 3 counters = 9: 5 + 1
    assert len(capped) == 6
    few = many[:3]
    assert services.cap_problems(few) == few


# ----------------------------------------------------------------------------- case 6: public status
def test_case6_public_status_shows_counts_and_ages_but_no_host_details(site, make_submission):
    b, client = site
    token, host = b.team("alpha"), b.team("host", is_host=True)
    assert upload(client, token, make_submission()).status_code == 202
    services.register_worker(b.sessions, "gpu-box-7-w1", hostname="gpu-box-7", pid=31337, evaluator_version="v")
    services.register_worker(b.sessions, "gpu-box-8-w2", hostname="gpu-box-8", pid=31338, evaluator_version="v")
    assert services.claim_job(b.sessions, "gpu-box-7-w1", b.config) is not None
    for who in (None, token):  # anonymous, and a participant
        public = client.get("/api/v1/status", headers=auth(who) if who else {})
        text = public.text
        for secret in ("gpu-box", "31337", "31338", "w1", "w2", '"worker"', '"hostname"', '"pid"', '"id"'):
            assert secret not in text, secret
        st = public.json()
        assert st["worker_counts"] == {"total": 2, "alive": 2, "busy": 1}
        assert sorted(w["state"] for w in st["workers"]) == ["idle", "scoring"]
        assert all(isinstance(w["heartbeat_age_s"], float) for w in st["workers"])
        assert [set(r) for r in st["running"]] == [{"phase", "camera", "attempts", "started_at", "heartbeat_age_s"}]
        page = client.get("/status").text
        assert "gpu-box" not in page and "31337" not in page
    full = client.get("/api/v1/status", headers=auth(host)).json()
    assert {w["hostname"] for w in full["workers"]} == {"gpu-box-7", "gpu-box-8"}
    assert full["running"][0]["worker"] == "gpu-box-7-w1"
    page_login(client, host)
    assert "gpu-box-7" in client.get("/status").text


# ----------------------------------------------------------------------------- case 8: the host is told
class _Receiver:
    """A real HTTP server on 127.0.0.1 that records the JSON bodies POSTed to it."""

    def __init__(self) -> None:
        import http.server
        import json
        import threading

        received = self.received = []

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers["Content-Length"]))
                received.append((self.path, self.headers["Content-Type"], json.loads(body)))
                self.send_response(204)
                self.end_headers()

            def log_message(self, *args) -> None:
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hooks/failed"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def test_case8_notify_config_is_off_by_default_and_checked(tmp_path):
    from benchmark.server.config import ServerConfig
    from graspnet_planar.errors import ConfigError

    base = {"schema": 1, "benchmark": {"name": "b", "ground_truth": "gt"},
            "phase": [{"name": "p", "start": "2020-01-01T00:00:00Z", "end": "2099-01-01T00:00:00Z", "scenes": [0],
                       "protocol": "graspnet-1billion-v1"}]}  # fmt: skip
    assert not ServerConfig.from_dict(base, base_dir=tmp_path).notify.enabled
    on = ServerConfig.from_dict({**base, "notify": {"command": ["mail-host"], "webhook_url": "https://h/x"}},
                                base_dir=tmp_path).notify  # fmt: skip
    assert on.enabled and on.command == ("mail-host",) and on.webhook_url == "https://h/x"
    with pytest.raises(ConfigError, match="notify.webhook_url"):
        ServerConfig.from_dict({**base, "notify": {"webhook_url": "file:///etc/passwd"}}, base_dir=tmp_path)
    with pytest.raises(ConfigError, match="did you mean 'webhook_url'"):
        ServerConfig.from_dict({**base, "notify": {"webhook": "https://h"}}, base_dir=tmp_path)


def test_case8_failed_job_reaches_status_host_page_command_and_webhook(server_config, bench, make_submission,
                                                                        tmp_path):  # fmt: skip
    import json
    import sys

    from click.testing import CliRunner

    from benchmark.server.cli import server as server_cli
    from benchmark.server.config import NotifyConfig

    b = bench(server_config(phases=[phase("open")], queue={"max_attempts": 1}))
    token, host = b.team("alpha"), b.team("host", is_host=True)
    with app_client(b.config) as client:
        sid = upload(client, token, make_submission()).json()["id"]
    receiver = _Receiver()
    out = tmp_path / "notified.json"
    hook = f"import sys, pathlib; pathlib.Path({str(out)!r}).write_bytes(sys.stdin.buffer.read())"
    try:
        config = b.config.with_changes(notify=NotifyConfig(command=(sys.executable, "-c", hook),
                                                           webhook_url=receiver.url, timeout_s=20))  # fmt: skip
        claimed = services.claim_job(b.sessions, "w", config)
        assert services.fail_job(b.sessions, claimed.job_id, claimed.lease, public_error="the scorer failed (1 of 1)",
                                 host_log="Traceback: boom", retryable=True, config=config)  # fmt: skip
        assert len(receiver.received) == 1
    finally:
        receiver.close()
    path, content_type, event = receiver.received[0]
    assert path == "/hooks/failed" and content_type == "application/json"
    assert event["event"] == "job_failed" and event["submission"] == sid and event["team"] == "alpha"
    assert event["benchmark"] == "test-bench" and "boom" in event["host_log_tail"]
    assert json.loads(out.read_text())["submission"] == sid  # the command got the same event on stdin
    # server status lists it; the host page shows it (with the log); participants get 403
    shown = CliRunner().invoke(server_cli, ["status", "--config", str(b.config_path)])
    assert shown.exit_code == 0, shown.output
    assert f"submission {sid} (alpha, open, realsense)" in shown.output and "the scorer failed" in shown.output
    with app_client(b.config) as client:
        page_login(client, token)
        assert client.get("/host/failures").status_code == 403
        page_login(client, host)
        page = client.get("/host/failures")
        assert page.status_code == 200 and sid[:12] in page.text and "Traceback: boom" in page.text


def test_case8_notifications_stay_off_when_not_configured(server_config, bench, make_submission):
    b = bench(server_config(phases=[phase("open")], queue={"max_attempts": 1}))
    token = b.team("alpha")
    with app_client(b.config) as client:
        upload(client, token, make_submission())
    receiver = _Receiver()
    try:
        claimed = services.claim_job(b.sessions, "w", b.config)
        assert services.fail_job(b.sessions, claimed.job_id, claimed.lease, public_error="x", host_log="y",
                                 retryable=True, config=b.config)  # fmt: skip
    finally:
        receiver.close()
    assert receiver.received == [] and not b.config.notify.enabled
