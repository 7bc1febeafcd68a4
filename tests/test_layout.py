"""The house rules of the layout, checked on a fresh interpreter: ``service`` never loads torch or ``training``;
the perception core (everything outside ``service/api/``, and ``training``) never loads the web stack."""

import json
import subprocess
import sys

import pytest

from tests.conftest import REPO

WEB_STACK = ("fastapi", "starlette", "uvicorn", "prometheus_client")


def _core_modules() -> list[str]:
    """Every module of ``service`` outside ``service.api``, and of ``training``, found on disk."""
    names = []
    for package in ("service", "training"):
        for path in sorted((REPO / package).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            if parts[:2] == ("service", "api") or parts[-1] == "__main__":
                continue
            names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def _loaded_after_import(modules: list[str], forbidden: tuple[str, ...]) -> list[str]:
    code = (
        f"import importlib, json, sys\nfor m in {modules!r}: importlib.import_module(m)\n"
        f"print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & {set(forbidden)!r})))"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_service_never_imports_training_or_torch():
    service = ["service.api.app", "service.api.cli", *[m for m in _core_modules() if m.startswith("service")]]
    assert _loaded_after_import(service, ("torch", "training", "onnx", "trimesh")) == []


@pytest.mark.parametrize("package", ["service", "training"])
def test_the_core_never_imports_the_web_stack(package):
    modules = [m for m in _core_modules() if m.split(".")[0] == package]
    assert len(modules) > 10
    assert _loaded_after_import(modules, WEB_STACK) == []


def test_the_check_sees_a_web_import():
    assert _loaded_after_import(["service.api.app"], WEB_STACK) == sorted(WEB_STACK[:2] + WEB_STACK[3:])
