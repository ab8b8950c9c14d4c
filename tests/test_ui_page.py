"""The operators' page end to end in headless Chromium, during a simulated run.

Debian's /usr/bin/chromium, driven by playwright (scripts/test.sh installs it). The page
must show the robot moving (its 3D links where the twin's joints put them), an order's
state changing, Hold/Unhold with `--ui-control`, and leave a screenshot.
"""

from __future__ import annotations

import datetime as dt
import json
import time
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import Page, sync_playwright

from tests.conftest import PREFIX, free_port, get_json, raw_session, start_service, stop_service, wait_ready
from tests.test_service import order
from twin.cell import load_cell
from twin.robot import load_robot

pytestmark = pytest.mark.slow

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader"]  # WebGL on the CPU


def poll(page: Page, script: str, until, timeout: float = 30.0, every: float = 0.1):  # noqa: ANN001, ANN201
    deadline = time.monotonic() + timeout
    value = None
    while time.monotonic() < deadline:
        value = page.evaluate(script)
        if until(value):
            return value
        time.sleep(every)
    raise AssertionError(f"{script} never satisfied the condition; last value {value!r}")


def wait_up(svc, timeout: float = 60.0) -> None:  # noqa: ANN001
    """Until the service says it is up (its twin answers earlier, while the plant still starts)."""
    deadline = time.monotonic() + timeout
    while " up (sim" not in svc.log():
        assert svc.alive() and time.monotonic() < deadline, svc.log()
        time.sleep(0.2)


def test_page_follows_a_simulated_run(tmp_path: Path) -> None:
    assert Path(CHROMIUM).exists(), "Debian's chromium is missing: scripts/test.sh installs it"
    ui = free_port()
    svc = start_service(tmp_path, "--ui", str(ui), "--ui-control", time_scale=100)
    mes = raw_session(connect=[svc.endpoint])
    errors: list[str] = []
    try:
        wait_ready(svc, mes)
        wait_up(svc)
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"), executable_path=CHROMIUM, headless=True, args=FLAGS,
                viewport={"width": 1440, "height": 900})
            page = ctx.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"http://127.0.0.1:{ui}/")
            poll(page, "() => window.cellPage.frames", lambda n: n > 0, 20)
            assert page.evaluate("() => window.cellPage.has3d()"), "the 3D view did not start (WebGL)"
            assert page.evaluate("() => window.cellPage.control") is True
            p0 = np.array(page.evaluate("() => window.cellPage.linkPosition('link_6')"))

            now = get_json(mes, f"{PREFIX}/twin/state")[0]["ts"]  # the cell's clock
            due = now + 1.0  # a promise no schedule keeps: the page must show the order late
            mes.put(f"{PREFIX}/mes/orders/UI-1", json.dumps(order("UI-1", due=due)))
            seen: list[str] = []

            def progressed(v: dict) -> bool:
                if v["state"] and (not seen or seen[-1] != v["state"]):
                    seen.append(v["state"])
                return v["state"] in ("in_progress", "done") and np.linalg.norm(np.array(v["link6"]) - p0) > 0.01

            poll(page, "() => ({state: window.cellPage.orderState('UI-1'),"
                       " link6: window.cellPage.linkPosition('link_6')})", progressed, 40, 0.05)
            assert len(seen) >= 2 and seen[0] in ("accepted", "planned"), seen  # the page saw the state change
            # the drawn robot is where forward kinematics of the twin's joints puts it
            twin_q, drawn = page.evaluate("() => [window.cellPage.twin.robot.joints,"
                                          " window.cellPage.linkPosition('link_6')]")
            robot = load_robot(load_cell())
            np.testing.assert_allclose(drawn, robot.link_transforms(twin_q)["link_6"][:3, 3], atol=1e-3)
            row = page.locator('tr[data-order-id="UI-1"]')
            assert row.get_attribute("data-state") in ("in_progress", "done")
            # its promise, as given (UTC), and the schedule's forecast after it, marked late
            assert row.locator("td.due").text_content() == dt.datetime.fromtimestamp(due, dt.UTC).strftime("%H:%M")
            poll(page, "() => document.querySelector('tr[data-order-id=\"UI-1\"] td.finish').dataset.late",
                 lambda v: v == "true", 30, 0.1)

            page.click("#btn-hold")
            poll(page, "() => document.querySelector('#packml').textContent", lambda s: s == "Held", 15)
            held = get_json(mes, f"{PREFIX}/twin/state")[0]
            assert held["packml_state"] == "Held"  # the cell itself, not only the page
            page.click("#btn-unhold")
            poll(page, "() => document.querySelector('#packml').textContent", lambda s: s == "Execute", 15)

            poll(page, "() => window.cellPage.orderState('UI-1')", lambda s: s in ("done", "failed"), 60, 0.2)
            assert page.evaluate("() => window.cellPage.orderState('UI-1')") == "done"
            events = page.evaluate("() => window.cellPage.alarms.events.map(e => e.message)")
            assert any("held by operator page" in m for m in events), events
            shot = tmp_path / "operators-page.png"
            page.screenshot(path=str(shot))
            ctx.close()
        data = shot.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
        assert errors == [], errors
    finally:
        mes.close()
        assert stop_service(svc) == 0, svc.log()
