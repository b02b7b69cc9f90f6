"""A recording in a real viewer: rerun's own web viewer (``rerun --serve-web``, the SDK's version)
runs in headless Chromium on its software rasterizer, opens a recorded sim episode, and the
screenshot must show the blueprint's layout really rendered.

The viewer draws everything into one canvas (its page has no accessible text), so the screenshot
is read with OCR (Debian's ``tesseract``): every panel title of the blueprint must be there (not
the loading or welcome screen, no panel missing), each title locates its panel, and the panels
must hold what the recording logged: the sonar fan, polar and CNN-input panels show an image
(grey-level spread and share of pixels off the panel's background), the belief and posterior panels
show bars in their colours and the class names beside them.

Needs ``/usr/bin/chromium`` (or ``$ACTIVE_FLS_CHROMIUM``), ``tesseract`` and playwright (the
``test`` extra); ``make setup`` installs them. Without them the test fails, it does not skip.
``ACTIVE_FLS_VIEWER_SCREENSHOT=docs/rerun_viewer.png`` copies the screenshot there when it passes.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

RERUN_CLI = Path(sys.executable).with_name("rerun")
CHROMIUM = Path(os.environ.get("ACTIVE_FLS_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1600, "height": 900}
VIEWER_TIMEOUT_S = 150.0
"""From starting the server to a screenshot that passes (the wasm viewer needs 20-40 s on 2 cores)."""
TIMELINE_PX = 50
"""Height of the time panel at the bottom of the viewer (below every view)."""

PANEL_TITLES = {
    "world": ("world",),
    "metrics": ("entropy", "information", "gain"),
    "fan": ("sonar", "fan"),
    "polar": ("sonar", "polar"),
    "cnn_input": ("cnn", "input"),
    "belief": ("belief", "after", "the", "look"),
    "posterior": ("cnn", "posterior"),
    "actions": ("actions", "and", "decision"),
    "episode": ("episode",),
}
"""Each panel of the sim blueprint (agents.recording.log.episode_blueprint) by the first words of its title."""
IMAGE_PANELS = ("fan", "polar", "cnn_input")
BAR_COLOURS = {"belief": (60, 120, 255), "posterior": (255, 140, 0)}
"""RGB of the bars (agents.recording.log)."""


@dataclasses.dataclass(frozen=True)
class Word:
    text: str
    left: int
    top: int
    width: int
    height: int
    line: tuple[int, int, int]


def ocr_words(rgb: np.ndarray) -> list[Word]:
    """Words tesseract reads in ``rgb``. The darkest channel of each pixel is read, upscaled twice:
    the viewer's text is small, and the class names are blue or orange on light grey, which plain
    grey conversion turns into low contrast."""
    gray = cv2.resize(np.asarray(rgb).min(axis=2), None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    with tempfile.TemporaryDirectory() as folder:
        image = Path(folder) / "screen.png"
        cv2.imwrite(str(image), gray)
        result = subprocess.run(["tesseract", str(image), "-", "--psm", "11", "tsv"], capture_output=True,
                                text=True, timeout=60, env={**os.environ, "OMP_THREAD_LIMIT": "1"})
    if result.returncode != 0:
        raise RuntimeError(f"tesseract failed: {result.stderr.strip()}")
    words = []
    for row in result.stdout.splitlines()[1:]:
        fields = row.split("\t")
        if len(fields) < 12 or not fields[11].strip():
            continue
        block, paragraph, line = (int(v) for v in fields[2:5])
        left, top, width, height = (int(v) // 2 for v in fields[6:10])
        words.append(Word(fields[11].strip(), left, top, width, height, (block, paragraph, line)))
    return words


def _norm(text: str) -> str:
    return re.sub(r"[^a-z0-9-]", "", text.lower())


def find_title(words: list[Word], title: tuple[str, ...]) -> Word | None:
    """The top-most run of ``words`` on one line reading ``title``; returned as its first word."""
    found = []
    for i in range(len(words) - len(title) + 1):
        run = words[i:i + len(title)]
        if all(_norm(w.text) == t for w, t in zip(run, title)) and len({w.line for w in run}) == 1:
            found.append(run[0])
    return min(found, key=lambda w: (w.top, w.left), default=None)


def panel_boxes(titles: dict[str, Word], size: tuple[int, int]) -> dict[str, tuple[int, int, int, int]]:
    """(x0, y0, x1, y1) of each panel's body, from the titles alone: a panel starts at its title,
    ends left of the nearest title to its right in the same row (else the nearest to the right
    below it: a panel beside a taller one), and above the nearest title
    below it whose panel overlaps it in x, else at the viewer's edges."""
    height, width = size
    lefts = {name: max(word.left - 28, 0) for name, word in titles.items()}  # the view icon left of a title
    rights = {}
    for name, word in titles.items():
        right = [(abs(w.top - word.top) >= 8, lefts[other]) for other, w in titles.items()
                 if w.left > word.left + 40 and w.top >= word.top - 8]
        rights[name] = min(right, default=(False, width))[1]  # same row first, else below
    boxes = {}
    for name, word in titles.items():
        x0, x1 = lefts[name], rights[name]
        below = [w.top - 8 for other, w in titles.items() if w.top > word.top + 30
                 and lefts[other] < x1 - 10 and rights[other] > x0 + 10]
        boxes[name] = (x0, word.top + word.height + 12, x1, min(below, default=height - TIMELINE_PX))
    return boxes


@dataclasses.dataclass
class Verdict:
    problems: list[str]
    titles: dict[str, Word]
    boxes: dict[str, tuple[int, int, int, int]]
    names_seen: list[str]

    @property
    def ok(self) -> bool:
        return not self.problems


def judge_screenshot(rgb: np.ndarray, class_names: tuple[str, ...], true_class: str,
                     panels: tuple[str, ...] = tuple(PANEL_TITLES), words: list[Word] | None = None) -> Verdict:
    """What is wrong with a screenshot of the sim episode's layout (nothing: it rendered)."""
    words = ocr_words(rgb) if words is None else words
    problems = []
    titles = {}
    for name in panels:
        word = find_title(words, PANEL_TITLES[name])
        if word is None:
            problems.append(f"panel title {' '.join(PANEL_TITLES[name])!r} not on screen")
        else:
            titles[name] = word
    boxes = panel_boxes(titles, rgb.shape[:2])
    for name in IMAGE_PANELS:
        if name not in boxes:
            continue
        x0, y0, x1, y1 = boxes[name]
        body = rgb[y0:y1, x0:x1].astype(np.int32)
        if body.size == 0:
            problems.append(f"panel {name} has no body")
            continue
        flat = body.reshape(-1, 3)
        colours, counts = np.unique(flat, axis=0, return_counts=True)
        background = colours[np.argmax(counts)]
        off_background = float(np.mean(np.abs(flat - background).sum(axis=1) > 60))
        spread = float(cv2.cvtColor(body.astype(np.uint8), cv2.COLOR_RGB2GRAY).std())
        if off_background < 0.10 or spread < 15.0:
            problems.append(f"panel {name} looks empty: {off_background:.1%} of pixels off its background, "
                            f"grey spread {spread:.1f}")
    names_seen = []
    for name, colour in BAR_COLOURS.items():
        if name not in boxes:
            continue
        x0, y0, x1, y1 = boxes[name]
        body = rgb[y0:y1, x0:x1].astype(np.int32)
        bar_pixels = int(np.sum(np.abs(body - np.array(colour)).sum(axis=-1) < 40))
        if bar_pixels < 400:
            problems.append(f"panel {name} shows no bars ({bar_pixels} pixels of the bar colour)")
        inside = [_norm(w.text) for w in words if x0 <= w.left < x1 and y0 <= w.top < y1]
        seen = [c for c in class_names if c in inside]
        names_seen += [f"{name}:{c}" for c in seen]
        if true_class not in seen or len(seen) < len(class_names) // 2:
            problems.append(f"panel {name}: class names not readable beside the bars "
                            f"({len(seen)} of {len(class_names)} read, true class {'' if true_class in seen else 'not '}"
                            f"among them)")
    return Verdict(problems, titles, boxes, names_seen)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _require_tools() -> None:
    missing = [str(p) for p in (CHROMIUM, RERUN_CLI) if not p.exists()]
    if shutil.which("tesseract") is None:
        missing.append("tesseract")
    if missing:
        pytest.fail(f"the viewer test needs {', '.join(missing)}: run `make setup` (installs chromium and "
                    f"tesseract-ocr with apt-get)")


def screenshot_viewer(rrd: Path, out: Path, accept, timeout_s: float = VIEWER_TIMEOUT_S) -> tuple[np.ndarray, object]:
    """Serve ``rrd`` with rerun's web viewer, open it in headless Chromium and take screenshots
    into ``out`` until ``accept(rgb)`` returns a passing verdict or ``timeout_s`` runs out;
    returns the last screenshot and verdict."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as error:
        pytest.fail(f"playwright is missing ({error}): run `make setup` (the test extra pins it)")
    web_port, grpc_port = _free_port(), _free_port()
    log = out.with_suffix(".server.log")
    deadline = time.monotonic() + timeout_s
    with log.open("w") as server_log:
        server = subprocess.Popen([str(RERUN_CLI), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port",
                                   str(web_port), "--port", str(grpc_port), "--threads", "1", str(rrd)],
                                  stdout=server_log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        url = f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
        with sync_playwright() as driver, tempfile.TemporaryDirectory() as profile:
            browser = driver.chromium.launch_persistent_context(
                profile, executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True, viewport=VIEWPORT)
            try:
                page = browser.new_page()
                while True:
                    try:
                        page.goto(url, timeout=10_000)
                        break
                    except Exception:  # the server is not listening yet
                        if time.monotonic() > deadline or server.poll() is not None:
                            raise
                        time.sleep(1.0)
                page.wait_for_selector("canvas", timeout=max(1.0, deadline - time.monotonic()) * 1e3)
                time.sleep(15.0)  # the wasm app compiles and lays out meanwhile; no screenshot is useful earlier
                while True:
                    page.screenshot(path=str(out), timeout=max(1.0, deadline - time.monotonic()) * 1e3)
                    rgb = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB)
                    verdict = accept(rgb)
                    print(f"screenshot at {timeout_s - (deadline - time.monotonic()):.0f} s: "
                          f"{verdict.problems or 'rendered'}", flush=True)
                    if verdict.ok or time.monotonic() > deadline:
                        return rgb, verdict
                    time.sleep(3.0)
            finally:
                browser.close()
    finally:
        _stop_group(server)


def _stop_group(process: subprocess.Popen) -> None:
    """Stop ``process`` and its children: ``.venv/bin/rerun`` is a Python launcher whose child, the
    viewer binary, would outlive a plain terminate. The group is the one it was started in."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            break
        try:
            process.wait(timeout=10)
            break
        except subprocess.TimeoutExpired:
            continue
    process.wait()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sim_episode_renders_in_the_web_viewer(tmp_path):
    from agents.recording.files import record_episode
    from agents.recording.log import EpisodeMetadata
    from sonar_render import ARIS_EXPLORER_3000
    from tests.recording_fixtures import sim_episode, sim_look_table

    _require_tools()
    table = sim_look_table(tmp_path / "sim")
    env, agent, spec = sim_episode(table)
    rrd = tmp_path / "sim_episode.rrd"
    record = record_episode(rrd, env, agent, spec, 3, EpisodeMetadata(agent="sweep", seed=3, source="sim"),
                            ARIS_EXPLORER_3000)
    true_class = table.class_names[record.label]
    shot = tmp_path / "viewer.png"
    start = time.monotonic()
    _, verdict = screenshot_viewer(rrd, shot, lambda rgb: judge_screenshot(rgb, table.class_names, true_class))
    elapsed = time.monotonic() - start
    assert verdict.ok, (f"the viewer did not render the layout within {VIEWER_TIMEOUT_S:.0f} s "
                        f"(screenshot {shot}, server log {shot.with_suffix('.server.log')}): {verdict.problems}")
    print(f"viewer rendered in {elapsed:.0f} s; class names read: {verdict.names_seen}")
    target = os.environ.get("ACTIVE_FLS_VIEWER_SCREENSHOT")
    if target:
        shutil.copyfile(shot, target)


def test_judge_rejects_a_blank_or_loading_screen():
    blank = np.full((900, 1600, 3), 255, dtype=np.uint8)
    verdict = judge_screenshot(blank, ("can", "valve"), "can", words=[])
    assert not verdict.ok and len(verdict.problems) == len(PANEL_TITLES)


DOC_SCREENSHOT = Path(__file__).resolve().parents[1] / "docs" / "rerun_viewer.png"


def test_judge_accepts_the_doc_screenshot_and_rejects_it_with_panels_blanked():
    """The checks on a known good screenshot (docs/rerun_viewer.png, taken by the test above): it
    passes; with the polar panel or the belief bars painted over, it fails, naming the panel."""
    from sim.catalogue import DEBRIS_NAMES
    from tests.recording_fixtures import SIM_OBJECT

    _require_tools()
    rgb = cv2.cvtColor(cv2.imread(str(DOC_SCREENSHOT)), cv2.COLOR_BGR2RGB)
    words = ocr_words(rgb)
    good = judge_screenshot(rgb, DEBRIS_NAMES, SIM_OBJECT, words=words)
    assert good.ok, good.problems
    for panel in ("polar", "belief"):
        x0, y0, x1, y1 = good.boxes[panel]
        blanked = rgb.copy()
        blanked[y0:y1, x0:x1] = 255
        kept = [w for w in words if not (x0 <= w.left < x1 and y0 <= w.top < y1)]
        bad = judge_screenshot(blanked, DEBRIS_NAMES, SIM_OBJECT, words=kept)
        assert any(f"panel {panel}" in problem for problem in bad.problems), (panel, bad.problems)
