"""A real browser (Debian's Chromium driven by Playwright) on a live server: the public leaderboard,
the status page, logging in, a submission's page, and the whole flow with JavaScript switched off."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from .conftest import new_team, phase, start_live_server, write_config

CHROMIUM = os.environ.get("GRASPNET_PLANAR_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tiny_tree, tmp_path_factory, make_submission):
    """A live server with one inline worker, and one scored submission of team 'browser-team'."""
    from benchmark.server.client import BenchmarkClient

    config = write_config(tmp_path_factory.mktemp("browser_server"), tiny_tree, phases=[phase("open")])
    live = start_live_server(config, workers_inline=1)
    try:
        token = new_team(config, "browser-team")
        with BenchmarkClient(live.url, token) as client:
            view = client.submit(make_submission(labels=True, n=300), "open", method="browser net")
            view = client.wait(view["id"], timeout=300, poll=0.5)
        assert view["status"] == "finished", view
        live.token, live.submission = token, view  # type: ignore[attr-defined]
        yield live
    finally:
        live.stop()


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no Chromium at {CHROMIUM} (`make test` installs Debian's chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


def open_page(browser, *, javascript: bool = True):
    context = browser.new_context(java_script_enabled=javascript)
    page = context.new_page()
    page.errors = []  # console errors (a CSP violation would show here)
    page.on("console", lambda m: page.errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    return context, page


def test_public_leaderboard_and_status(server, browser):
    context, page = open_page(browser)
    try:
        page.goto(server.url + "/")
        page.click("text=Open")
        page.wait_for_url("**/phases/open")
        board = page.locator("#leaderboard-realsense")
        first = board.locator("tbody tr").first
        assert "browser-team" in first.inner_text() and "browser net" in first.inner_text()
        assert first.locator("td").first.inner_text().strip() == "1"
        ap = server.submission["scores"]["all/AP"]
        assert f"{ap:.2f}" in first.inner_text()
        assert "No scored submissions yet." in page.locator("#leaderboard-kinect").inner_text()
        assert page.evaluate("getComputedStyle(document.querySelector('header')).backgroundColor") != "rgba(0, 0, 0, 0)"

        page.goto(server.url + "/status")
        workers = page.locator("#workers").inner_text()
        assert "idle" in workers and "inline-" not in workers  # worker ids are for the host only
        assert "1 of 1 worker alive" in page.locator("#worker-counts").inner_text()
        assert "0 submissions queued" in page.locator("#queue-length").inner_text()
        assert page.errors == []
    finally:
        context.close()


def test_login_and_submission_page(server, browser):
    context, page = open_page(browser)
    try:
        page.goto(server.url + "/submissions")
        page.wait_for_url("**/login?next=/submissions")
        page.fill("#token", server.token)
        page.click("#login")
        page.wait_for_url("**/submissions")
        assert page.locator("#viewer").inner_text() == "browser-team"
        cookies = {c["name"]: c for c in context.cookies()}
        assert cookies["gpp_session"]["httpOnly"] and cookies["gpp_session"]["sameSite"] == "Strict"
        assert page.evaluate("document.cookie").find("gpp_session") == -1  # not readable by scripts
        page.click(f"text={server.submission['id'][:12]}")
        page.wait_for_url(f"**/submissions/{server.submission['id']}")
        assert page.locator("#status").inner_text() == "finished"
        assert "all/AP" in page.locator("#scores").inner_text()
        page.click("text=Log out")
        page.wait_for_url(server.url + "/")
        assert page.locator("header a[href='/login']").count() == 1 and page.locator("#viewer").count() == 0
        assert page.errors == []
    finally:
        context.close()


def test_everything_works_without_javascript(server, browser, make_submission):
    context, page = open_page(browser, javascript=False)
    try:
        page.goto(server.url + "/phases/open")
        assert "browser-team" in page.locator("#leaderboard-realsense").inner_text()
        page.goto(server.url + "/login")
        page.fill("#token", server.token)
        page.click("#login")
        page.wait_for_url("**/submissions")
        page.goto(server.url + "/phases/open/submit")
        page.set_input_files("#file", str(make_submission(seed=3)))
        page.fill("#method", "no-js upload")
        page.check("#extra_data")
        page.click("#upload")
        page.wait_for_url("**/submissions/*")
        assert page.locator("#status").inner_text() in ("queued", "running", "finished")
        assert "no-js upload" in page.locator("#submission").inner_text()
        page.goto(server.url + "/status")
        assert page.locator("#workers").count() == 1
        assert page.errors == []
    finally:
        context.close()
