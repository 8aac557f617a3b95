"""The Python examples in the docs run as written (from the repository root)."""

from __future__ import annotations

import os
import re

import pytest

from conftest import ROOT

PAGES = ["docs/API.md"]


def _blocks(page: str) -> list[str]:
    text = (ROOT / page).read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


@pytest.mark.parametrize("page", PAGES)
def test_python_examples_run(page, tmp_path, monkeypatch):
    blocks = _blocks(page)
    assert len(blocks) >= 5
    monkeypatch.chdir(ROOT)
    for i, code in enumerate(blocks):
        code = code.replace('"renders/my_fig04"', repr(os.fspath(tmp_path / "fig04")))
        exec(compile(code, f"{page} block {i}", "exec"), {"__name__": f"docs_{i}"})
