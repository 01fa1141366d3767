"""The hand-written signatures and parameter tables of docs/python.md and docs/gymnasium.md
match the code's, as `inspect.signature` reads it: a parameter added, renamed or given another
default fails here until the page says so too."""

import ast
import inspect
import re
from pathlib import Path

import pytest

import gradient_nbv as nbv

DOCS = Path(__file__).resolve().parents[2] / "docs"


def split_top_level(text):
    """`text` split at the commas outside brackets and quotes."""
    parts, depth, quote, current = [], 0, None, ""
    for c in text:
        if quote:
            quote = None if c == quote else quote
        elif c in "\"'":
            quote = c
        elif c in "([{":
            depth += 1
        elif c in ")]}":
            depth -= 1
        elif c == "," and depth == 0:
            parts.append(current.strip())
            current = ""
            continue
        current += c
    if current.strip():
        parts.append(current.strip())
    return parts


def documented_signature(page, name):
    """The parameters of the paragraph that opens with `` `name(...)`: ``, as (name, keyword-only,
    default or inspect.Parameter.empty) tuples."""
    text = (DOCS / page).read_text()
    m = re.search(r"^`" + re.escape(name) + r"\((.*?)\)`", text, re.M | re.S)
    assert m, f"{page} has no signature of {name}"
    params, keyword_only = [], False
    for part in split_top_level(" ".join(m.group(1).split())):
        if part == "*":
            keyword_only = True
            continue
        if part.startswith("**"):
            params.append((part, True, inspect.Parameter.empty))
            continue
        key, _, default = part.partition("=")
        value = ast.literal_eval(default) if default else inspect.Parameter.empty
        params.append((key.strip(), keyword_only, value))
    return params


def code_signature(fn):
    params = []
    for p in inspect.signature(fn).parameters.values():
        if p.name == "self":
            continue
        if p.kind is inspect.Parameter.VAR_KEYWORD:
            params.append(("**" + p.name, True, inspect.Parameter.empty))
            continue
        params.append((p.name, p.kind is inspect.Parameter.KEYWORD_ONLY, p.default))
    return params


@pytest.mark.parametrize("page,name,fn", [("python.md", "Trial", nbv.Trial), ("python.md", "run_experiment", nbv.run_experiment)])
def test_the_documented_signature_is_the_codes(page, name, fn):
    assert documented_signature(page, name) == code_signature(fn)


def table_rows(page, heading):
    """The first column's backticked names and the second column of the table after `heading`."""
    text = (DOCS / page).read_text()
    start = text.index(heading)
    rows = []
    for line in text[start:].splitlines()[1:]:
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if cells[0] and not set(cells[0]) <= set("-: "):
                rows.append(cells)
        elif rows:
            break
    return rows[1:]


def test_the_trial_argument_table_names_every_parameter():
    documented = set()
    for cells in table_rows("python.md", "`Trial(config=None"):
        documented.update(re.findall(r"`\*{0,2}(\w+)`", cells[0]))
    assert documented == {name.lstrip("*") for name, _, _ in code_signature(nbv.Trial)}


def test_the_environments_parameter_table_is_its_signature():
    from gradient_nbv.envs import TargetedNodeEnv

    table = {re.findall(r"`(\w+)`", cells[0])[0]: cells[1] for cells in table_rows("gymnasium.md", "## Parameters")}
    code = {p.name: p.default for p in inspect.signature(TargetedNodeEnv).parameters.values() if p.name != "experiment"}
    assert set(table) == set(code)
    for name, written in table.items():
        literal = written.strip("`").replace("2**20", str(1 << 20))
        try:
            value = ast.literal_eval(literal)
        except (ValueError, SyntaxError):
            continue  # a default in words ("the experiment's")
        assert value == code[name] or (isinstance(value, tuple) and tuple(code[name]) == value), name


def test_the_state_table_lists_every_field():
    source = inspect.getsource(nbv.State.__init__)
    fields = set(re.findall(r"self\.([a-z]\w*)\s*:", source))
    documented = set()
    for cells in table_rows("python.md", "### The state after view k"):
        documented.update(re.findall(r"`(\w+)`", cells[0]))
    assert documented == fields
