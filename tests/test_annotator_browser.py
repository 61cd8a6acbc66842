"""End-to-end: build a two-key-frame task in the annotator page, in headless Chromium.

The page is served by `AnnotatorApp` in this process; Debian's chromium, driven by
selenium through chromedriver, clicks and types like a person would. The saved task must
load and validate with `jaxvl.tasks.load_task`. Set JAXVL_SCREENSHOTS=DIR to keep the
screenshots (they are always written under the test's tmp_path).
"""

import os
import shutil
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        CHROMIUM is None or CHROMEDRIVER is None,
        reason="needs Debian's chromium and chromium-driver (bash scripts/ensure_browser.sh "
        "installs them)",
    ),
]

TIMEOUT = 40.0  # seconds for one page reaction; first JIT of a tool + software WebGL on busy cores


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def app(tmp_path):
    from jaxvl.viz.annotator import AnnotatorSession
    from jaxvl.viz.annotator.app import AnnotatorApp

    session = AnnotatorSession(name="browser_task", category="move", density=6e4)
    a = AnnotatorApp(session, port=_free_port(), out_dir=tmp_path / "saved_task")
    yield a
    a.stop()


@pytest.fixture
def driver():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="jaxvl-chromium-")
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
                 "--window-size=1400,1000"):
        opts.add_argument(flag)
    d = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    yield d
    d.quit()
    shutil.rmtree(profile, ignore_errors=True)


def _wait(what: str, cond, timeout: float = TIMEOUT):
    t0 = time.time()
    while time.time() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _button(d, label: str):
    from selenium.webdriver.common.by import By

    found = d.find_elements(By.XPATH, f"//button[normalize-space(.)='{label}']")
    return found[0] if found else None


def _click(d, label: str) -> None:
    b = _wait(f"button {label!r}", lambda: _button(d, label))
    d.execute_script("arguments[0].scrollIntoView({block: 'center'});", b)
    b.click()


def _field(d, label: str):
    from selenium.webdriver.common.by import By

    xp = (f"//label[normalize-space(.)='{label}']/ancestor::div[contains(@class,"
          "'mantine-Flex-root')][1]//*[self::input or self::textarea]")
    found = d.find_elements(By.XPATH, xp)
    return found[0] if found else None


def _type(d, label: str, text: str) -> None:
    from selenium.webdriver.common.keys import Keys

    f = _wait(f"field {label!r}", lambda: _field(d, label))
    d.execute_script("arguments[0].scrollIntoView({block: 'center'});", f)
    f.click()
    f.send_keys(Keys.CONTROL, "a")
    f.send_keys(Keys.DELETE)
    f.send_keys(text)


def _choose(d, label: str, option: str) -> None:
    """Pick `option` in the dropdown labelled `label` (a Mantine Select)."""
    from selenium.webdriver.common.by import By

    f = _wait(f"dropdown {label!r}", lambda: _field(d, label))
    d.execute_script("arguments[0].scrollIntoView({block: 'center'});", f)
    f.click()
    xp = f"//*[@role='option'][normalize-space(.)='{option}']"
    opt = _wait(f"option {option!r}", lambda: d.find_elements(By.XPATH, xp))
    opt[0].click()


def _page_says(d, text: str) -> bool:
    from selenium.webdriver.common.by import By

    return text in d.find_element(By.TAG_NAME, "body").text


@pytest.mark.slow
def test_build_a_two_keyframe_task_in_the_browser(app, driver, tmp_path):
    from jaxvl.tasks import load_task

    shots = Path(os.environ.get("JAXVL_SCREENSHOTS", tmp_path / "screenshots"))
    shots.mkdir(parents=True, exist_ok=True)
    s = app.session
    driver.get(f"http://127.0.0.1:{app.port}")
    _wait("the annotator panel", lambda: _button(driver, "Add object"))
    assert _page_says(driver, "jaxvl task annotator")
    driver.save_screenshot(str(shots / "0_start.png"))

    # Key frame 0: one red cube in the middle of the floor.
    _click(driver, "Add object")
    _wait("the cube in the session", lambda: s.scene.names == ["cube"])
    _wait("the page to confirm", lambda: _page_says(driver, "added 'cube'"))
    _click(driver, "Save as new key frame")
    _wait("key frame 0", lambda: len(s.keyframes) == 1 and _page_says(driver, "saved key frame 0"))
    driver.save_screenshot(str(shots / "1_keyframe0.png"))

    # Pick a tool: its pose sliders appear and its bodies are drawn.
    _choose(driver, "Tool", "gripper")
    _wait("the gripper in the session", lambda: s.scene.tool == "gripper")
    _wait("the gripper's pose sliders", lambda: _field(driver, "Tool gap between fingers"))

    # Key frame 1: the cube moved right twice by the move step (0.05).
    x0 = s.keyframes[0].positions().mean(axis=0)
    _click(driver, "right")
    _wait("the first move", lambda: s.center_of("cube")[0] > x0[0] + 0.04)
    _click(driver, "right")
    _wait("the second move", lambda: s.center_of("cube")[0] > x0[0] + 0.09)
    _click(driver, "Save as new key frame")
    _wait("key frame 1", lambda: len(s.keyframes) == 2 and _page_says(driver, "saved key frame 1"))

    # The stage instruction and the task name, typed into the page.
    text = "push the red cube to the right"
    _type(driver, "Instruction", text)
    _wait("the instruction in the session", lambda: s.stages[0].instruction == text)
    _type(driver, "Task name", "cube_to_the_right")
    driver.save_screenshot(str(shots / "2_stage.png"))
    _click(driver, "Save task")
    _wait("the saved task", lambda: _page_says(driver, "task saved and validated"))
    driver.save_screenshot(str(shots / "3_saved.png"))

    task = load_task(tmp_path / "saved_task")
    assert task.name == "cube_to_the_right" and task.category == "move"
    assert len(task.keyframes) == 2 and task.stages[0].instruction == text
    assert task.keyframes[1].tool == "gripper" and task.stages[0].tool == "gripper"
    shift = task.keyframes[1].positions().mean(0) - task.keyframes[0].positions().mean(0)
    assert np.allclose(shift, [0.1, 0.0, 0.0], atol=1e-4)
