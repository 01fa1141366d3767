"""Every Python example of the README and the user pages runs: each page's ```python blocks in
order, in one namespace (a later block may use an earlier one's names), in a scratch directory,
so a broken example fails the suite. A block right after an ``<!-- example: not run ... -->``
comment is skipped; the comment says why (a long training run, a package the tests do not
install)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", ROOT / "python" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
NOT_RUN = "<!-- example: not run"


def python_blocks(text):
    """The page's Python blocks that are to run, each with its first line's number."""
    blocks = []
    for m in re.finditer(r"^```python\n(.*?)^```", text, re.M | re.S):
        before = text[: m.start()].rstrip().splitlines()
        if before and before[-1].startswith(NOT_RUN):
            continue
        blocks.append((text[: m.start()].count("\n") + 2, m.group(1)))
    return blocks


def test_the_block_finder_skips_what_is_marked():
    page = "a\n```python\nx = 1\n```\n<!-- example: not run: long -->\n```python\ny = 2\n```\n"
    assert python_blocks(page) == [(3, "x = 1\n")]


@pytest.mark.parametrize("page", [p for p in PAGES if python_blocks(p.read_text())], ids=lambda p: p.name)
def test_every_python_example_runs(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": "__main__"}
    for line, code in python_blocks(page.read_text()):
        try:
            exec(compile(code, f"{page.relative_to(ROOT)}:{line}", "exec"), namespace)
        except Exception as e:  # noqa: BLE001 - the failing block is named, then the error re-raised
            raise AssertionError(f"the example at {page.relative_to(ROOT)}:{line} fails: {e!r}") from e
