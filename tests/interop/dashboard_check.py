#!/usr/bin/env python3
"""Drives the bench dashboard in a real browser (Debian's chromium, headless, through Python
Playwright with executable_path: Playwright's own browser download is not used).

1. Picks a library scenario with a fault and checks, starts it from the page, waits for its
   result: the plots hold samples, the events table shows the fault and the verdicts, the runs
   table links the artifacts (fetched). Saves a screenshot.
2. Pastes a long inline scenario, starts it, sees the sample count and the plotted time grow
   while it runs, stops it from the page and sees it stopped.

Prints one JSON line of what it saw; exits 1 with a message on the first thing that is wrong.
Used by tests/tests/issue_8_dashboard.rs.
"""

import argparse
import json
import sys
import time

from playwright.sync_api import sync_playwright

CRAWL = """name = "dashboard_crawl"
[output]
telemetry_period_ms = 10000
[drive]
[[drive.segment]]
kind = "hold"
speed_kmh = 20.0
duration_s = 36000.0
"""


# The page under test, for the state `fail` prints (what the page showed when a check failed).
PAGE = []


def fail(msg):
    print(f"dashboard_check: {msg}", file=sys.stderr)
    for page in PAGE:
        try:
            shown = page.evaluate(
                """() => ({run: window.dash.run, samples: window.dash.samples,
                    tmax: window.dash.tmax, events: window.dash.events.map((e) => e.kind).join(" "),
                    state: document.getElementById("run-state").textContent,
                    message: document.getElementById("message").textContent})"""
            )
            print(f"dashboard_check: the page showed {json.dumps(shown)}", file=sys.stderr)
        except Exception as e:  # the page may be what broke
            print(f"dashboard_check: cannot read the page: {e}", file=sys.stderr)
    sys.exit(1)


def wait(what, pred, timeout_s=60.0):
    """Polls pred until it is true: the page updates asynchronously (WebSocket messages, its
    500 ms run poll, redraws in animation frames), all later under load."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            fail(f"timed out after {timeout_s:.0f} s waiting for {what} (last saw {v!r})")
        time.sleep(0.1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--scenario", default="bms_timeout_safe_state")
    ap.add_argument("--screenshot", required=True)
    ap.add_argument(
        "--token",
        help="the server's --token: answer the page's prompt, run the scenario, check it streamed",
    )
    a = ap.parse_args()
    if a.token:
        return with_token(a)
    seen = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=a.chromium,
            headless=True,
            args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"],
        )
        page = browser.new_page(viewport={"width": 1400, "height": 1500})
        PAGE.append(page)
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on(
            "console",
            lambda m: errors.append(m.text) if m.type == "error" else None,
        )
        # Only this server: nothing from elsewhere (uPlot is embedded).
        foreign = []
        page.on(
            "request",
            lambda r: foreign.append(r.url)
            if not r.url.startswith(a.url.rstrip("/")) and not r.url.startswith("ws://" + a.url.split("://")[1].rstrip("/"))
            else None,
        )
        page.goto(a.url)
        page.wait_for_selector(f"#scenario option[value='{a.scenario}']", state="attached")
        wait("6 plots", lambda: page.locator(".uplot").count() == 6, timeout_s=30)

        # 1. A library scenario to its result.
        page.select_option("#scenario", a.scenario)
        page.click("#start")
        wait("the run to start", lambda: page.locator("#run-id").inner_text().strip())
        run_id = page.locator("#run-id").inner_text().strip()
        wait(
            "the run's result on the page",
            lambda: "finished" in page.locator("#run-state").inner_text(),
            timeout_s=120,
        )
        state = page.locator("#run-state").inner_text()
        if "pass" not in state:
            fail(f"run state shows {state!r}, expected a pass")
        wait(
            "the telemetry stream to finish",
            # t_s exists once the stream's header arrived: it may come after the run finished.
            lambda: page.evaluate("(window.dash.data.t_s || []).length") > 4000,
        )
        seen["library_samples"] = page.evaluate("window.dash.samples")
        speed_max = page.evaluate(
            "Math.max(...window.dash.data.vehicle_speed_kmh.filter(v => v !== null))"
        )
        if not speed_max > 40:
            fail(f"plotted speed peaks at {speed_max} km/h")
        seen["library_speed_max_kmh"] = speed_max
        wait(
            "check verdicts in the events table",
            lambda: page.locator("#events tr.ev-check").count() == 5,
        )
        wait(
            "the fault_open event in the table",
            lambda: page.locator("#events tr.ev-fault_open").count() == 1,
        )
        # The timeline is redrawn in the next animation frame, not with the table's rows.
        wait(
            "the fault bar on the timeline",
            lambda: page.locator("#timeline .fault-bar").count() == 1,
        )
        wait(
            "5 check markers on the timeline",
            lambda: page.locator("#timeline circle").count() == 5,
        )
        row = page.locator("#runs tbody tr", has_text=run_id)
        wait("the run in the runs table", lambda: row.count() == 1)
        link = row.locator("a", has_text="result.json")
        # The table lists the run when it starts, its artifacts after the refresh its end triggers.
        wait("the run's result.json in the runs table", lambda: link.count() == 1)
        href = link.get_attribute("href")
        resp = page.request.get(a.url.rstrip("/") + href)
        if resp.status != 200 or resp.json()["name"] != a.scenario:
            fail(f"{href}: {resp.status}")
        seen["artifact"] = href
        # The plots are drawn (uPlot paints into canvases).
        page.wait_for_timeout(500)
        page.screenshot(path=a.screenshot, full_page=True)

        # 2. A long inline run, watched live and stopped from the page.
        page.click("#inline summary")
        page.fill("#toml", CRAWL)
        page.click("#start-inline")
        wait(
            "a new run",
            lambda: page.locator("#run-id").inner_text().strip() not in ("", run_id),
        )
        crawl_id = page.locator("#run-id").inner_text().strip()
        wait("samples of the live run", lambda: page.evaluate("window.dash.samples") > 20)
        n1 = page.evaluate("window.dash.samples")
        t1 = page.evaluate("window.dash.tmax")
        wait(
            "the plot to update",
            lambda: page.evaluate("window.dash.samples") > n1 + 50
            and page.evaluate("window.dash.tmax") > t1,
        )
        seen["live_samples"] = [n1, page.evaluate("window.dash.samples")]
        # The badge follows the 500 ms poll: the first one may have seen the run still queued.
        wait(
            "the crawl to show running while it streams",
            lambda: "running" in page.locator("#run-state").inner_text(),
        )
        page.click("#stop")
        wait(
            "the run to stop",
            lambda: "stopped" in page.locator("#run-state").inner_text(),
        )
        seen["stopped"] = crawl_id

        # 3. The same inline scenario on the real-time clock, picked in the control panel.
        page.select_option("#clock", "realtime")
        page.click("#start-inline")
        wait(
            "a real-time run",
            lambda: page.locator("#run-id").inner_text().strip() not in ("", run_id, crawl_id),
        )
        rt_id = page.locator("#run-id").inner_text().strip()
        wait("samples of the real-time run", lambda: page.evaluate("window.dash.samples") > 5)
        resp = page.request.get(a.url.rstrip("/") + f"/runs/{rt_id}")
        if resp.status != 200 or resp.json()["clock"] != "realtime":
            fail(f"/runs/{rt_id}: {resp.status} {resp.text()}")
        page.click("#stop")
        wait(
            "the real-time run to stop",
            lambda: "stopped" in page.locator("#run-state").inner_text(),
        )
        page.select_option("#clock", "")
        seen["realtime"] = rt_id
        if errors:
            fail(f"errors in the page: {errors}")
        if foreign:
            fail(f"the page loaded from elsewhere: {foreign}")
        browser.close()
    print(json.dumps(seen))


def with_token(a):
    """The page asks for the token once; its HTTP calls carry it as a header and its streams as
    ?access_token (browsers cannot set headers on a WebSocket)."""
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=a.chromium,
            headless=True,
            args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"],
        )
        page = browser.new_page(viewport={"width": 1400, "height": 1500})
        prompts = []

        def answer(d):
            prompts.append(d.message)
            d.accept(a.token)

        page.on("dialog", answer)
        PAGE.append(page)
        page.goto(a.url)
        page.wait_for_selector(f"#scenario option[value='{a.scenario}']", state="attached")
        page.select_option("#scenario", a.scenario)
        page.click("#start")
        wait(
            "the run's result on the page",
            lambda: "finished" in page.locator("#run-state").inner_text(),
            timeout_s=120,
        )
        wait("streamed samples", lambda: page.evaluate("window.dash.samples") > 50)
        wait("streamed events", lambda: page.locator("#events tr.ev-end").count() == 1)
        if len(prompts) != 1:
            fail(f"expected one token prompt, got {prompts}")
        page.screenshot(path=a.screenshot, full_page=True)
        print(json.dumps({"prompts": len(prompts), "samples": page.evaluate("window.dash.samples")}))
        browser.close()


if __name__ == "__main__":
    main()
