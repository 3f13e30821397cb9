"""End-to-end: Playwright drives Debian's chromium (headless) through the editor (prompts, run, pause at
+4 s, edit, continue) and the QA page.

Needs ``pip install playwright`` and ``apt-get install chromium`` (``.ci/run`` installs it); never
``playwright install``. Set ``PROSIM_UPDATE_SCREENSHOTS=1`` to refresh ``docs/images/editor.png`` and
``docs/images/qa.png``.
"""

from __future__ import annotations

import os
import socket
import sqlite3
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.browser

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SCENE = 13
DOCS_IMAGES = Path(__file__).resolve().parents[2] / "docs" / "images"


def _wait_js(page, expression: str, timeout_s: float = 30.0) -> None:
    """Poll a JavaScript expression until it is true. ``page.wait_for_function`` compiles its string with
    ``new Function`` inside the page, which the server's Content-Security-Policy (no 'unsafe-eval') rightly
    refuses; ``page.evaluate`` runs through the DevTools protocol and is not subject to it."""
    import time

    deadline = time.monotonic() + timeout_s
    while not page.evaluate(expression):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {expression}")
        page.wait_for_timeout(50)


def _agent() -> str:
    """A moving vehicle near the SDC of the test scene, valid until the end (veh_17 in the shipped scenes)."""
    import prosim.api as ps
    from prosim.cli.commands.demo import pick_agents

    scene = ps.load_scene(f"embedded#{SCENE}")
    return scene.agents.ids[pick_agents(scene)[0]]


def _unprompted_distance_to(goal: np.ndarray, index: int, current_index: int) -> float:
    """Distance to ``goal`` at +8 s of the same agent in an unprompted rollout of the server's policy."""
    import prosim.api as ps

    scene = ps.load_scene(f"embedded#{SCENE}")
    rollout = ps.simulator("default").rollout([scene], None, num_rollouts=1, seed=0)
    slot = list(rollout.agent_index[0]).index(index)
    return float(np.linalg.norm(rollout.position[0, 0, slot, 79] - goal))


def _save_small(png: bytes, path: Path) -> None:
    """Write a screenshot for the docs as a 128-colour palette PNG (a third of the size)."""
    import io

    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.open(io.BytesIO(png)).convert("RGB").quantize(128).save(path, optimize=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    import uvicorn

    from prosim.server import ServerConfig, create_app

    db = tmp_path_factory.mktemp("qa") / "qa.sqlite"
    port = _free_port()
    srv = uvicorn.Server(
        uvicorn.Config(create_app(ServerConfig(qa_db=db)), host="127.0.0.1", port=port, log_level="warning")
    )
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.time() + 30
    while not srv.started:
        if time.time() > deadline or not thread.is_alive():
            pytest.fail("uvicorn did not start")
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}", db
    srv.should_exit = True
    thread.join(10)


@pytest.fixture(scope="module")
def browser():
    if not os.path.exists(CHROMIUM):
        msg = f"{CHROMIUM} not found (apt-get install chromium)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield b
        b.close()


def _screen(page, x: float, y: float) -> tuple[float, float]:
    """Page coordinates of scene-frame point (x, y) on the editor canvas."""
    sx, sy = page.evaluate("([x, y]) => window.prosimEditor.view.toScreen(x, y)", [x, y])
    box = page.locator("#map").bounding_box()
    assert 0 <= sx <= box["width"] and 0 <= sy <= box["height"], f"point ({x}, {y}) is off the canvas"
    return box["x"] + sx, box["y"] + sy


def test_editor_goal_sketch_run_and_qa(server, browser, tmp_path):
    url, db = server
    page = browser.new_page(viewport={"width": 1200, "height": 760})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{url}/?scene={SCENE}")
    page.wait_for_selector("body[data-ready='1']", timeout=30_000)
    scene = page.evaluate("window.prosimEditor.state.scene")
    agent = _agent()
    i = scene["agents"]["ids"].index(agent)
    ci = scene["current_index"]
    start = np.asarray(scene["agents"]["position"][i][ci])

    # select the agent by clicking its box
    page.mouse.click(*_screen(page, *start))
    assert page.evaluate("window.prosimEditor.state.selected") == i
    assert agent in page.inner_text("#selected")

    # goal: a click at the agent's logged position 8 s ahead, reached at t = 8 s (the labeler's
    # convention: a goal is the last future position and its time)
    goal = np.asarray(scene["agents"]["position"][i][ci + 80])
    page.click("#mode-goal")
    page.fill("#goal-t", "8")
    page.mouse.click(*_screen(page, *goal))
    g = page.evaluate(f"window.prosimEditor.state.prompts[{i}].goal")
    assert g["t"] == 8 and np.hypot(g["x"] - goal[0], g["y"] - goal[1]) < 1.0

    # sketch: drag from the agent to the goal
    page.click("#mode-sketch")
    path = [start + (goal - start) * f for f in np.linspace(0, 1, 12)]
    page.mouse.move(*_screen(page, *path[0]))
    page.mouse.down()
    for q in path[1:]:
        page.mouse.move(*_screen(page, *q), steps=3)
    page.mouse.up()
    sketch = np.asarray(page.evaluate(f"window.prosimEditor.state.prompts[{i}].sketch"))
    assert 2 <= len(sketch) <= 16 and np.linalg.norm(sketch[-1] - goal) < 1.5

    # an action tag with a time range, and text via the <A_i> autocomplete
    page.select_option("#tag-type", "KeepSpeed")
    page.fill("#tag-start", "0")
    page.fill("#tag-end", "3")
    page.click("#add-tag")
    page.click("#text")
    page.keyboard.type(f"<A_{i}")
    page.wait_for_selector("#autocomplete:not([hidden])")
    assert f"<A_{i}>" in page.inner_text("#autocomplete")
    page.keyboard.press("Enter")
    page.keyboard.type(" keeps its lane.")
    assert page.input_value("#text") == f"<A_{i}> keeps its lane."
    prompts = page.evaluate("window.prosimEditor.buildPrompts()")
    assert prompts["agents"][0]["actions"] == [{"tag": "KeepSpeed", "t_start": 0, "t_end": 3}]

    # run the closed-loop rollout
    page.click("#run")
    page.wait_for_selector("body[data-rollout]", timeout=60_000)
    r = page.evaluate("window.prosimEditor.state.rollout")
    slot = r["agent_index"].index(i)
    pos = np.asarray(r["position"][0][slot])  # [T, 2]
    assert len(pos) == 80
    d0, d_goal = np.linalg.norm(start - goal), np.linalg.norm(pos[79] - goal)
    d_free = _unprompted_distance_to(goal, i, ci)
    assert d_goal < d0, (d0, d_goal)  # moved toward its goal
    assert d_goal < d_free - 1.0, (d_goal, d_free)  # closer than without prompts
    status = page.inner_text("#status")
    assert "rollout ready" in status
    # the sentence grammar reads the sentence (no time phrase: the whole scene) as a KeepLane tag
    assert "text: 1 of 1 sentence(s) read as tags" in status, status
    # scrub the timeline to +4 s and check the drawn step
    page.evaluate(
        "(v) => { const t = document.getElementById('timeline'); t.value = v;"
        " t.dispatchEvent(new Event('input')); }",
        ci + 40,
    )
    assert page.inner_text("#time-label") == "t = +4.0 s"
    video = page.get_attribute("#export-video", "href")
    assert video.endswith("/video.mp4")
    # pause at +4 s, give the agent a new goal from there on, continue
    prev = page.evaluate("window.prosimEditor.state.rollout")
    page.click("#pause-edit")
    assert page.evaluate("window.prosimEditor.state.editAt") == 4.0  # +4 s is a re-plan time
    assert page.evaluate("window.prosimEditor.state.step") == ci + 40
    assert "+4.0 s" in page.inner_text("#edit-at")
    here = np.asarray(page.evaluate(f"window.prosimEditor.state.traj.position[{i}][{ci + 40}]"))
    page.click("#mode-select")
    page.mouse.click(*_screen(page, *here))
    assert page.evaluate("window.prosimEditor.state.selected") == i
    page.click("#mode-goal")
    page.fill("#goal-t", "3")
    new_goal = here + np.array([0.5, 0.5])  # stop about where it is, 3 s after the change
    page.mouse.click(*_screen(page, *new_goal))
    edited = page.evaluate("window.prosimEditor.buildPrompts()")
    assert edited["agents"][0]["goal"]["t"] == 8  # the start prompts are kept
    (entry,) = edited["schedule"]
    assert entry["at"] == 4.0 and entry["mode"] == "replace" and entry["agents"][0]["agent"] == agent
    g2 = entry["agents"][0]["goal"]
    assert g2["t"] == 3 and np.hypot(g2["x"] - new_goal[0], g2["y"] - new_goal[1]) < 1.0
    assert "from 4.0 s" in page.inner_text("#prompt-list")
    old_id = page.get_attribute("body", "data-rollout")
    page.click("#continue")
    _wait_js(page, f"document.body.dataset.rollout !== '{old_id}'", 60.0)
    cont = page.evaluate("window.prosimEditor.state.rollout")
    assert page.evaluate("window.prosimEditor.state.step") == ci + 40  # the view stays at the pause
    p_prev, p_cont = np.asarray(prev["position"][0]), np.asarray(cont["position"][0])
    # the same seed: every agent is identical up to the pause (common random numbers) ...
    np.testing.assert_array_equal(p_prev[:, :40], p_cont[:, :40])
    # ... and the edited agent moves differently from it
    assert np.abs(p_prev[slot, 40:] - p_cont[slot, 40:]).max() > 0.5
    # the server's prompts.json records the schedule
    saved = page.evaluate("(u) => fetch(u).then((r) => r.json())", cont["prompts_url"])
    assert saved["schedule"][0]["at"] == 4.0 and saved["schedule"][0]["agents"][0]["goal"]["t"] == 3.0
    page.click("#edit-start")
    assert page.evaluate("window.prosimEditor.state.editAt") is None
    # pan and zoom: the wheel zooms in around the cursor, a right-drag pans
    box = page.locator("#map").bounding_box()
    mid = (box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    scale0 = page.evaluate("window.prosimEditor.view.scale")
    page.mouse.move(*mid)
    page.mouse.wheel(0, -300)
    _wait_js(page, f"window.prosimEditor.view.scale > {scale0 * 1.2}")
    cx0 = page.evaluate("window.prosimEditor.view.cx")
    page.mouse.down(button="right")
    page.mouse.move(mid[0] + 100, mid[1], steps=5)
    page.mouse.up(button="right")
    scale1 = page.evaluate("window.prosimEditor.view.scale")
    assert page.evaluate("window.prosimEditor.view.cx") == pytest.approx(cx0 - 100 / scale1, abs=1e-3)
    page.mouse.wheel(0, 300)
    page.evaluate(f"(() => {{ const v = window.prosimEditor.view; v.cx = {cx0}; v.draw(); }})()")
    shot = tmp_path / "editor.png"
    page.locator("main").screenshot(path=str(shot))
    assert shot.stat().st_size > 10_000
    if os.environ.get("PROSIM_UPDATE_SCREENSHOTS"):
        _save_small(page.locator("main").screenshot(), DOCS_IMAGES / "editor.png")

    # the QA page: record one verdict and read it back from SQLite
    page.goto(f"{url}/qa?scene={SCENE}")
    page.wait_for_selector("body[data-ready='1']", timeout=30_000)
    first = page.locator("#tags tbody tr").first
    step0 = page.evaluate("window.prosimQA.qa.step")
    first.click()
    _wait_js(page, f"window.prosimQA.qa.step > {step0 - 5} + 3")  # the tag is playing
    assert page.inner_text("#current-tag").startswith(page.evaluate("window.prosimQA.qa.tags[0].agent"))
    agent, tag = (page.evaluate(f"window.prosimQA.qa.tags[0].{k}") for k in ("agent", "tag"))
    first.locator("button[data-verdict='Wrong Time']").click()
    page.wait_for_selector("#tags tbody tr >> nth=0 >> button.chosen", timeout=10_000)
    with sqlite3.connect(db) as con:
        rows = con.execute("SELECT agent, tag, verdict FROM verdicts").fetchall()
    assert (agent, tag, "Wrong Time") in rows
    assert tag in page.inner_text("#stats")
    if os.environ.get("PROSIM_UPDATE_SCREENSHOTS"):
        _save_small(page.locator("main").screenshot(), DOCS_IMAGES / "qa.png")
    assert not errors, errors
    page.close()
