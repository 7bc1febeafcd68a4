"""The README's layout table names every module, script and benchmark that is there, and nothing that is not."""

from __future__ import annotations

import re

import pytest

from tests.conftest import REPO


def _row(path: str) -> str:
    for line in (REPO / "README.md").read_text().splitlines():
        if line.startswith(f"| `{path}` |"):
            return line
    raise AssertionError(f"no README layout row for {path}")


def _named(row: str) -> set[str]:
    return set(re.findall(r"`([A-Za-z_][\w.]*/?)`", row.split("|")[2]))


def _on_disk(folder: str) -> set[str]:
    """Modules (stem), packages (``name/``) and shell scripts of ``folder``, as the table names them."""
    root = REPO / folder
    names = set()
    for path in root.iterdir():
        if path.name.startswith(("_", ".")) or path.name == "build":
            continue
        if path.is_dir():
            names.add(f"{path.name}/")
        elif path.suffix == ".py":
            names.add(path.stem)
        elif path.suffix == ".sh":
            names.add(path.name)
    return names


@pytest.mark.parametrize("folder", ["service", "service/api", "training", "benchmarks"])
def test_every_module_is_in_the_layout_table(folder):
    missing = _on_disk(folder) - _named(_row(f"{folder}/"))
    assert not missing, f"README layout row {folder}/ does not name {sorted(missing)}"


@pytest.mark.parametrize("folder", ["service", "service/api", "training", "benchmarks"])
def test_the_layout_table_names_only_what_is_there(folder):
    known = _on_disk(folder) | {"part-batch", "part-serve", "part-train"}
    sub = {n for path in (REPO / folder).iterdir() if path.is_dir() for n in _on_disk(f"{folder}/{path.name}")}
    stale = _named(_row(f"{folder}/")) - known - sub - {"unknown", "api/"}
    assert not stale, f"README layout row {folder}/ names {sorted(stale)}, which are not in {folder}/"
