"""``/docs`` (Swagger UI) and ``/redoc`` load with no network: every file they reference is served by the service."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.settings import Settings


@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_docs_reference_only_local_urls_that_answer(path):
    client = TestClient(create_app(Settings()))
    html = client.get(path)
    assert html.status_code == 200
    urls = re.findall(r"""(?:src|href)=["']([^"']+)["']|url:\s*['"]([^'"]+)['"]""", html.text)
    urls = [a or b for a, b in urls] + re.findall(r'spec-url="([^"]+)"', html.text)
    assert urls, html.text
    for url in urls:
        assert url.startswith("/"), f"{path} references {url}"
        assert client.get(url).status_code == 200, url
    assert "/openapi.json" in urls


@pytest.mark.parametrize(("path", "rendered"), [("/docs", ".swagger-ui .info .title"), ("/redoc", ".api-info h1")])
def test_docs_render_in_a_browser_without_network(browser, served_url, path, rendered):
    context = browser.new_context()
    outside: list[str] = []

    def route(r):
        if r.request.url.startswith(served_url) or r.request.url.startswith("data:"):
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    context.route("**/*", route)  # the network beyond the service is cut off
    page = context.new_page()
    page.goto(served_url + path)
    page.wait_for_selector(rendered, timeout=15_000)
    assert "Part perception" in page.text_content(rendered)
    # ReDoc's bundle links its "API docs by Redocly" logo to a CDN image; offline only that picture is missing
    assert not [u for u in outside if not u.endswith("redoc.ly/redoc/logo-mini.svg")], outside
    context.close()
