"""The dashboard in a real headless Chromium against a real ``swarm serve`` on loopback.

It loads, shows a run, its win-rate plot gains points while the run trains, a refused
request's detail is shown, a checkpoint's replay plays, and its Stop button stops the run;
a finished cross-play is drawn as a heat map with its ratings below; the browser logs no
JavaScript error meanwhile.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.serving import Server, small_run

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
# Long enough to still be training while the browser looks; stopped at the end.
DASH_RUN = small_run(name="dash <run>", episodes=3000, checkpoint_every=20)
# The scripted ladder, every pair for a few battles of the small battle.
LADDER = ("random", "greedy", "tactical")
CROSSPLAY = {
    "policies": [
        {"name": name, "group": "scripted", "policy": {"kind": "scripted", "name": name}}
        for name in LADDER
    ],
    "episodes": 4,
    "scenario": {"n_red": 2, "n_blue": 2, "max_steps": 30},
}

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One server for the module's tests (it takes tens of seconds to start)."""
    srv = Server(tmp_path_factory.mktemp("dashboard") / "runs")
    try:
        yield srv.start()
    finally:
        srv.stop()  # SIGINT: the server suspends what still runs, then exits


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        why = "needs /usr/bin/chromium and /usr/bin/chromedriver: `make test` installs them"
        if os.environ.get("CI", "").lower() in ("true", "1"):
            pytest.fail(f"{why}; in CI a dashboard left untested is a failure, not a skip")
        pytest.skip(why)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1400,1000",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
    ):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    try:
        yield driver
    finally:
        driver.quit()


def wait_until(check: Any, timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def points(driver: Any, chart: str) -> int:
    return int(driver.find_element("id", chart).get_attribute("data-points"))


def row_text(driver: Any, run_id: str) -> str | None:
    """The run's row as text, read in one go: the table is rebuilt every refresh."""
    css = f'#runs tr[data-run-id="{run_id}"]'
    return driver.execute_script(  # type: ignore[no-any-return]
        "const row = document.querySelector(arguments[0]); return row && row.innerText", css
    )


def frame(driver: Any) -> int:
    return int(driver.find_element("id", "replay-frame").text.split("/")[0])


def js_errors(driver: Any) -> list[str]:
    """SEVERE console entries, less the 422 the test provokes on purpose (and favicons)."""
    out = []
    for entry in driver.get_log("browser"):
        text = entry["message"]
        expected = "/scale" in text and "422" in text
        if entry["level"] == "SEVERE" and not expected and "favicon" not in text:
            out.append(text)
    return out


def test_dashboard_follows_scales_replays_and_stops_a_run(server: Server, browser: Any) -> None:
    run_id = server.submit(DASH_RUN)["id"]
    browser.get(f"{server.url}/#run={run_id}")
    assert browser.title == "UAV swarm training"

    # The run's row, with its name (inserted as text, not markup) and state.
    assert "dash <run>" in wait_until(lambda: row_text(browser, run_id), 20, "the run's row")
    wait_until(lambda: "running" in (row_text(browser, run_id) or ""), 60, "the run running")

    # The win-rate plot grows while the run trains (history first, then the event stream).
    first = wait_until(lambda: points(browser, "plot-win"), 60, "win-rate points")
    wait_until(lambda: points(browser, "plot-win") > first, 30, "the win-rate plot to grow")
    wait_until(lambda: points(browser, "plot-throughput"), 30, "throughput points")

    # A refused request shows the API's detail.
    workers = browser.find_element("id", "scale-workers")
    workers.clear()
    workers.send_keys("0")
    browser.find_element("id", "scale-button").click()
    message = browser.find_element("id", "message")
    wait_until(lambda: "workers" in message.text, 10, "the 422 detail")
    assert message.get_attribute("class") == "error"

    # A checkpoint's replay plays: the frame counter advances.
    wait_until(
        lambda: browser.find_elements("css selector", "#replay-episode option"), 60, "a checkpoint"
    )
    browser.find_element("id", "replay-play").click()
    wait_until(lambda: frame(browser) >= 10, 60, "the replay to advance")
    assert browser.find_element("id", "replay-acmi").get_attribute("href").endswith("format=acmi")

    # Stop.
    browser.find_element("id", "stop-button").click()
    server.wait_for(run_id, lambda r: r["state"] == "stopped", timeout=60)
    state = browser.find_element("id", "run-state")
    wait_until(lambda: state.text == "stopped", 10, "the page to show the run stopped")

    assert js_errors(browser) == []


def finished_crossplay(server: Server, job_id: str) -> dict[str, Any] | None:
    r = server.get(f"/crossplay/{job_id}")
    assert r.status_code == 200, r.text
    job = r.json()
    assert job["state"] != "failed", job["reason"]
    return job if job["state"] == "succeeded" else None  # type: ignore[no-any-return]


def rating_names(driver: Any) -> list[str]:
    return driver.execute_script(  # type: ignore[no-any-return]
        "return Array.from(document.querySelectorAll('#crossplay-ratings tr'),"
        " (tr) => tr.cells[1].textContent)"
    )


def test_dashboard_draws_a_crossplay_heat_map(server: Server, browser: Any) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    r = server.post("/crossplay", json=CROSSPLAY)
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    job = wait_until(lambda: finished_crossplay(server, job_id), 120, "the cross-play")

    browser.get(server.url + "/")
    heatmap = browser.find_element("id", "crossplay-heatmap")
    wait_until(lambda: heatmap.get_attribute("data-cells") == "9", 20, "a 3 x 3 heat map")
    row = f'#crossplay-jobs tr[data-crossplay-id="{job_id}"]'
    listed = browser.find_element("css selector", row).text
    assert "succeeded" in listed and "3 / 3" in listed

    # The ratings, best first as the API ranks them.
    assert rating_names(browser) == [r["name"] for r in job["result"]["ratings"]]
    assert sorted(rating_names(browser)) == sorted(LADDER)
    assert "Value" in browser.find_element("id", "crossplay-equilibrium").text

    # Hovering a cell (row greedy, column random) shows its battles.
    browser.execute_script("arguments[0].scrollIntoView({block: 'center'})", heatmap)
    left, top, cell = map(float, heatmap.get_attribute("data-grid").split())
    size = heatmap.size
    x, y = left + 0.5 * cell - size["width"] / 2, top + 1.5 * cell - size["height"] / 2
    ActionChains(browser).move_to_element_with_offset(heatmap, int(x), int(y)).perform()
    details = browser.find_element("id", "crossplay-cell")
    wait_until(lambda: "greedy against random" in details.text, 10, "the cell's details")
    assert "over 8 battles" in details.text and "draws" in details.text

    assert js_errors(browser) == []


def league_rows(driver: Any) -> dict[str, list[str]]:
    return driver.execute_script(  # type: ignore[no-any-return]
        "const out = {}; for (const tr of document.querySelectorAll('#league-table tbody tr'))"
        " out[tr.dataset.member] = Array.from(tr.cells, (td) => td.textContent); return out"
    )


def test_dashboard_shows_a_league_pool_as_it_trains(server: Server, browser: Any) -> None:
    mappo = {"kind": "mappo", "config": {"hidden": [16, 16], "segment_steps": 10, "epochs": 1}}
    league = {"kind": "league", "anchors": ["greedy"], "snapshot_every": 40, "max_members": 3}
    run_id = server.submit(small_run(name="league", red=mappo, blue=league, episodes=3000))["id"]
    browser.get(f"{server.url}/#run={run_id}")
    wait_until(lambda: browser.find_element("id", "league").is_displayed(), 60, "the pool")
    rows = wait_until(lambda: league_rows(browser).get("anchor:greedy"), 60, "the anchor's row")
    assert rows[1] == "anchor"
    # Snapshots join while it trains, and the battle counts grow without a reload.
    wait_until(
        lambda: any(m.startswith("snapshot:") for m in league_rows(browser)), 90, "a snapshot"
    )
    first = int(league_rows(browser)["anchor:greedy"][3])
    wait_until(
        lambda: int(league_rows(browser)["anchor:greedy"][3]) > first, 60, "the games to grow"
    )
    assert "league: snapshot:" in browser.find_element("id", "log").text
    server.post(f"/runs/{run_id}/stop")
    server.wait_for(run_id, lambda r: r["state"] in ("stopped", "succeeded"), timeout=60)
    assert js_errors(browser) == []


def test_dashboard_reads_and_follows_a_run_with_an_accounts_token(
    tmp_path: Path, browser: Any
) -> None:
    """On a server with accounts the page sends the token it is given on every read, and
    follows the run's event stream with it (EventSource cannot send one)."""
    import httpx

    from services.control.accounts import create_user
    from services.control.store import Store

    data_dir = tmp_path / "runs"
    store = Store(f"sqlite:///{data_dir / 'swarm.db'}")
    member = create_user(store, "ana", "member")[1]
    viewer = create_user(store, "vic", "viewer")[1]
    store.close()
    server = Server(data_dir, env={"SWARM_ACCOUNTS": "true"}).start()
    try:
        reply = httpx.post(
            f"{server.url}/runs",
            json={"config": small_run(name="guarded", episodes=3000)},
            headers={"Authorization": f"Bearer {member}"},
            timeout=60,
        )
        assert reply.status_code == 201, reply.text
        run_id = reply.json()["id"]
        browser.get(f"{server.url}/")
        browser.execute_script("localStorage.setItem('swarm-token', arguments[0])", viewer)
        browser.get(f"{server.url}/#run={run_id}")
        browser.refresh()  # a new hash alone does not reload: the page reads the token on load
        browser.get_log("browser")  # drop the first load's 401s, from before it had the token
        wait_until(lambda: "running" in (row_text(browser, run_id) or ""), 90, "the run running")
        first = wait_until(lambda: points(browser, "plot-win"), 60, "win-rate points")
        wait_until(lambda: points(browser, "plot-win") > first, 60, "the plot to grow (events)")
        # A viewer may not stop it: the page shows the API's reason.
        browser.find_element("id", "stop-button").click()
        message = browser.find_element("id", "message")
        wait_until(lambda: "may only read" in message.text, 10, "the 403 detail")
        severe = [e for e in js_errors(browser) if "403" not in e]
        assert severe == []
        stop = httpx.post(
            f"{server.url}/runs/{run_id}/stop",
            headers={"Authorization": f"Bearer {member}"},
            timeout=60,
        )
        assert stop.status_code == 202
    finally:
        server.stop()
