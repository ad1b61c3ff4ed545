"""kisa-report: the page is built from a real annotated video dataset and opened in headless
Chromium (Debian's ``chromium``, driven by Playwright; ``.ci/run`` installs it when missing)."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from data_helpers import mixed_annotations

from kisa_lerobot.commands.report import main
from kisa_lerobot.data.writer import write_annotated_dataset

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _require_chromium() -> None:
    if not Path(CHROMIUM).exists():
        message = "chromium is not installed: apt-get install -y chromium (bash .ci/run does it)"
        if os.environ.get("CI"):
            pytest.fail(message)  # CI must run the browser test, never skip it
        pytest.skip(message)


def open_in_chromium(html: Path, profile: Path, screenshot: Path) -> dict:
    """Load ``html`` headless; what the page did: console errors, requests, sections, images."""
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    errors, requests = [], []
    with sync_playwright() as p:
        browser = p.chromium.launch_persistent_context(
            str(profile),
            executable_path=CHROMIUM,
            headless=True,
            args=CHROMIUM_FLAGS,
            viewport={"width": 1200, "height": 900},
        )
        try:
            page = browser.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda r: requests.append(r.url))
            page.goto(html.as_uri(), wait_until="load")
            info = page.evaluate(
                """() => ({
                    sections: [...document.querySelectorAll('section.episode')].map(s => s.id),
                    images: document.images.length,
                    broken: [...document.images].filter(i => !(i.complete && i.naturalWidth > 0)).length,
                    review: [...document.querySelectorAll('#review tr.flag')].map(r => r.innerText),
                })"""
            )
            for attempt in range(3):  # headless Chromium now and then fails a capture ("Unable to
                try:  # capture screenshot") while it composites; the page itself is checked above
                    page.screenshot(path=str(screenshot), full_page=False)
                    break
                except PlaywrightError:
                    if attempt == 2:
                        raise
                    page.wait_for_timeout(500)
        finally:
            browser.close()
    return {**info, "errors": errors, "requests": requests}


def test_report_of_an_annotated_dataset_in_a_browser(synthetic, annotated_root, tmp_path, capsys):
    _require_chromium()
    source, truth, library, _ = synthetic
    predicted = write_annotated_dataset(source, mixed_annotations(truth), library, tmp_path / "predicted")
    html = tmp_path / "report.html"
    main([f"--root={predicted}", f"--output={html}", f"--ground_truth_root={annotated_root}"])
    assert f"report: {html}" in capsys.readouterr().out
    text = html.read_text(encoding="utf-8")
    assert not re.search(r"""(src|href)=["'](https?:|//)""", text)  # nothing to fetch
    assert "Strict F1 @100" in text and "F1 @100" in text  # ground truth: both kinds of metrics
    assert text.count('<section class="episode"') == len(truth)

    shot = tmp_path / "report.png"
    seen = open_in_chromium(html, tmp_path / "profile", shot)
    assert seen["errors"] == []
    assert seen["requests"] == [html.as_uri()] or all(
        u == html.as_uri() or u.startswith("data:") for u in seen["requests"]
    ), seen["requests"]
    assert seen["sections"] == [f"episode-{e}" for e in sorted(truth)]
    # filmstrips (one thumbnail per keyframe), one plot per episode, two summary histograms
    keyframes = sum(len(a.keyframes) for a in mixed_annotations(truth).values())
    assert seen["images"] == keyframes + len(truth) + 2 and seen["broken"] == 0
    assert seen["review"] and "unknown skill" in seen["review"][0]  # unknown segments come first

    from PIL import Image

    pixels = np.asarray(Image.open(shot).convert("L"), dtype=np.float64)
    assert pixels.shape == (900, 1200)
    assert (pixels < 200).mean() > 0.02 and pixels.std() > 20  # text, tables and plots, not a blank page
    if os.environ.get("KISA_REPORT_SCREENSHOT"):  # to look at it by hand
        shutil.copy(shot, os.environ["KISA_REPORT_SCREENSHOT"])


def test_report_errors_and_a_dataset_labelled_by_another_tool(synthetic, annotated_root, tmp_path, capsys):
    html = tmp_path / "r.html"
    html.write_text("mine")
    with pytest.raises(SystemExit):
        main([f"--root={annotated_root}", f"--output={html}"])
    assert "r.html already exists" in capsys.readouterr().err and html.read_text() == "mine"
    with pytest.raises(SystemExit):
        main([f"--root={annotated_root}", f"--output={tmp_path / 'x.html'}", "--episodes=[7]"])
    assert "Episodes [7] are not in" in capsys.readouterr().err

    # another tool's labels: subtask rows only, no columns, no meta/skills.json -> its texts are the skills
    from lerobot.datasets.dataset_tools import modify_features

    from kisa_lerobot.data import KEYFRAME, SKILL_CONFIDENCE, SKILL_INDEX, open_dataset

    rows_only = tmp_path / "rows_only"
    modify_features(
        open_dataset(root=annotated_root),
        remove_features=[KEYFRAME, SKILL_INDEX, SKILL_CONFIDENCE],
        output_dir=rows_only,
    )
    assert not (rows_only / "meta/skills.json").exists()
    main([f"--root={rows_only}", "--episodes=[0]"])
    page = (tmp_path / "rows_only_report.html").read_text(encoding="utf-8")
    _, truth, library, _ = synthetic
    assert "the dataset&#x27;s subtask texts (no library given)" in page
    assert page.count('<section class="episode"') == 1
    assert all(library.texts[s.skill] in page for s in truth[0].segments)
