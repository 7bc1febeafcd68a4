"""The page at ``GET /`` in a real browser (Playwright + Debian's chromium) against a started ``part-serve``."""

from __future__ import annotations

import json

import httpx
import pytest

from tests.conftest import SAMPLE_FRAMES


@pytest.fixture
def page(browser, served_url):
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    outside: list[str] = []
    page.on(
        "request",
        lambda r: None if r.url.startswith(served_url) or r.url.startswith("data:") else outside.append(r.url),
    )
    page.goto(served_url + "/")
    yield page
    context.close()
    assert not outside, f"the page fetched from outside the service: {outside}"


def test_page_and_its_files_are_served(served_url):
    html = httpx.get(served_url + "/", timeout=5)
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")
    for asset in ("/static/page.js", "/static/png.js", "/static/page.css"):
        assert asset in html.text and httpx.get(served_url + asset, timeout=5).status_code == 200
    samples = httpx.get(served_url + "/samples.json", timeout=5).json()
    assert [s["name"] for s in samples] == ["coseg001", "coseg009"]
    for key in ("rgb", "depth", "segments", "options", "truth"):
        assert httpx.get(served_url + samples[0][key], timeout=5).status_code == 200


def test_uploaded_sample_frame_is_drawn_with_legend_and_object(page, tmp_path):
    name = "coseg002"
    page.set_input_files("#rgb", str(SAMPLE_FRAMES / f"{name}.rgb.png"))
    page.set_input_files("#depth", str(SAMPLE_FRAMES / f"{name}.depth.png"))
    page.set_input_files("#segments", str(SAMPLE_FRAMES / f"{name}.segments.png"))
    page.fill("#options", (SAMPLE_FRAMES / f"{name}.json").read_text())
    page.click("#send-upload")
    page.wait_for_selector("#objects .object", timeout=15_000)

    answer = json.loads(page.text_content("#raw-json"))
    parts = [p for obj in answer["objects"] for p in obj["parts"]]
    truth = json.loads((SAMPLE_FRAMES / f"{name}.truth.json").read_text())
    assert sorted(p["segment_id"] for p in parts) == sorted(map(int, truth["parts"]))  # every segment answered
    legend = page.locator("#legend .part-label").all_text_contents()
    assert sorted(legend) == sorted({p["label"] or f"unclassified: {p['status']}" for p in parts})
    assert page.locator(".object-label").all_text_contents() == [answer["objects"][0]["object_class"]["label"]]
    box = page.text_content("#objects .object p")
    assert "box u " in box and "rotation" in box
    assert page.locator("#objects svg.compass").count() == 1
    assert set(page.locator("#timings th").all_text_contents()) >= {"decode", "preprocess", "model", "total"}
    assert page.is_hidden("#error")
    # The segments were coloured: the canvas differs from the grey frame under the parts.
    coloured = page.evaluate(
        """() => { const c = document.getElementById('frame'); const d = c.getContext('2d')
                  .getImageData(0, 0, c.width, c.height).data; let n = 0;
                  for (let k = 0; k < d.length; k += 4) if (d[k] !== d[k + 1] || d[k + 1] !== d[k + 2]) n++;
                  return n; }"""
    )
    assert coloured > 1000
    page.screenshot(path=str(tmp_path / "page.png"), full_page=True)
    assert (tmp_path / "page.png").stat().st_size > 10_000


def test_bundled_sample_marks_parts_against_truth(page):
    page.select_option("#sample", "coseg009")
    page.wait_for_function("document.getElementById('options').value.includes('depth_scale')")
    page.click("#send-sample")
    page.wait_for_selector("#objects .object", timeout=15_000)
    marks = page.locator("#objects .right, #objects .wrong").count()
    assert marks == 4  # the object's class and its three parts, each right or wrong against coseg009.truth.json


def test_a_bad_file_shows_the_service_error(page):
    page.set_input_files("#rgb", files=[{"name": "rgb.png", "mimeType": "image/png", "buffer": b"not an image"}])
    page.set_input_files("#depth", str(SAMPLE_FRAMES / "coseg001.depth.png"))
    page.set_input_files("#segments", str(SAMPLE_FRAMES / "coseg001.segments.png"))
    page.click("#send-upload")
    page.wait_for_selector("#error:not([hidden])", timeout=10_000)
    text = page.text_content("#error")
    assert "HTTP 4" in text and "rgb" in text, text
    assert page.is_hidden("#result")
