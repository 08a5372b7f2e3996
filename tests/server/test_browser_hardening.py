"""Issue 15's page cases in a real browser (Debian's Chromium through Playwright) on a live server:
a retired phase's submissions stay listed and marked (case 1), the public status page hides host
details (case 6), and failed jobs are on a host-only page (case 8)."""

from __future__ import annotations

import pytest

from .conftest import new_team, phase, start_live_server, write_config
from .test_browser import browser, open_page  # noqa: F401 (the module-scoped Chromium fixture)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def retired_site(tiny_tree, tmp_path_factory, make_submission):
    """Team 'rt-team' submitted to phase 'quota'; the host restarted the server without that phase."""
    from benchmark.server import db, services
    from benchmark.server.config import ServerConfig
    from benchmark.server.storage import ArtefactStore

    folder = tmp_path_factory.mktemp("retired_site")
    old = write_config(folder / "old", tiny_tree, f"sqlite:///{folder / 'bench.db'}",
                       [phase("open", scenes=[0]), phase("quota", scenes=[0])],
                       server={"artefacts": str(folder / "artefacts")})  # fmt: skip
    new = write_config(folder / "new", tiny_tree, f"sqlite:///{folder / 'bench.db'}", [phase("open", scenes=[0])],
                       server={"artefacts": str(folder / "artefacts")})  # fmt: skip
    config = ServerConfig.load(old)
    db.upgrade(config.database)
    token = new_team(old, "rt-team")
    host = new_team(old, "rt-host", is_host=True)
    engine = db.make_engine(config.database)
    try:
        with db.session_factory(engine)() as s:
            team = services.get_team(s, "rt-team")
            sub = services.accept_submission(s, config, ArtefactStore(config.artefacts), team, "quota",
                                             make_submission(scenes=(0,)))  # fmt: skip
            public_id = sub.public_id
    finally:
        engine.dispose()
    live = start_live_server(new)  # the start-up fails the retired phase's queued job
    live.token, live.host, live.submission = token, host, public_id  # type: ignore[attr-defined]
    try:
        yield live
    finally:
        live.stop()


def login(page, url: str, token: str) -> None:
    page.goto(url + "/login")
    page.fill("#token", token)
    page.click("#login")
    page.wait_for_url("**/submissions")


def test_case1_browser_retired_phase_submission_is_listed_and_marked(retired_site, browser):  # noqa: F811
    context, page = open_page(browser)
    try:
        login(page, retired_site.url, retired_site.token)
        row = page.locator("#submissions tbody tr").filter(has_text=retired_site.submission[:12])
        assert row.count() == 1 and "phase retired" in row.inner_text() and "failed" in row.inner_text()
        row.locator("a").click()
        page.wait_for_url(f"**/submissions/{retired_site.submission}")
        assert page.locator("#status").inner_text() == "failed"
        assert "phase retired" in page.locator("#phase").inner_text()
        assert "was retired by the host" in page.locator("#public-error").inner_text()
        assert page.errors == []
    finally:
        context.close()


def test_case6_and_case8_browser_status_hides_hosts_and_failures_are_host_only(retired_site, browser):  # noqa: F811
    context, page = open_page(browser)
    try:
        page.goto(retired_site.url + "/status")
        assert page.locator("#worker-counts").count() == 1
        login(page, retired_site.url, retired_site.token)
        assert page.locator("a[href='/host/failures']").count() == 0
        response = page.goto(retired_site.url + "/host/failures")
        assert response is not None and response.status == 403
    finally:
        context.close()
    context, page = open_page(browser)
    try:
        login(page, retired_site.url, retired_site.host)
        page.click("a[href='/host/failures']")
        page.wait_for_url("**/host/failures")
        table = page.locator("#failures").inner_text()
        assert retired_site.submission[:12] in table and "rt-team" in table and "retired" in table
        assert page.errors == []
    finally:
        context.close()
