"""Screenshot of the page at ``GET /`` on a bundled sample frame, served with the shipped model (docs/page.png).

    python benchmarks/page_screenshot.py [--model models/part-perception.onnx] [--sample coseg001]
        [--out docs/page.png] [--width 1280]

Starts ``part-serve`` on a free port, opens the page in Debian's chromium (Playwright), perceives the sample
and saves the full page; prints the answer's object class and timings.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from PIL import Image  # noqa: E402

from service.api.local_server import start_server  # noqa: E402
from tests.browser import chromium  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(REPO / "models" / "part-perception.onnx"))
    parser.add_argument("--sample", default="coseg001")
    parser.add_argument("--out", default=str(REPO / "docs" / "page.png"))
    parser.add_argument("--width", type=int, default=1280)
    args = parser.parse_args()
    with start_server(args.model) as server, chromium() as browser:
        page = browser.new_page(viewport={"width": args.width, "height": 800})
        page.goto(server.url + "/")
        page.wait_for_function("document.getElementById('model-info').textContent.includes('inputs')")
        page.select_option("#sample", args.sample)
        page.wait_for_function("document.getElementById('options').value.includes('depth_scale')")
        page.click("#send-sample")
        page.wait_for_selector("#objects .object", timeout=30_000)
        answer = json.loads(page.text_content("#raw-json"))
        page.screenshot(path=args.out, full_page=True)
    # 256 colours keep the committed picture small (the page is flat colours and one grey frame)
    Image.open(args.out).convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT).save(args.out, optimize=True)
    for k, obj in enumerate(answer["objects"]):
        cls = obj["object_class"]
        print(f"object {k + 1}: {cls['label']} {cls['probability']:.3f}, rotation {obj['rotation']['degrees']:.1f} deg")
    print("timings_ms:", answer["timings_ms"])
    print("wrote", args.out)


if __name__ == "__main__":
    main()
