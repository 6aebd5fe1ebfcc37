"""Every module opens with what it is in a few lines, and links the doc that says the rest
(docs/architecture.md's "Every module" places it)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.support.paths import REPO

MOST_LINES = 6
"""A module docstring's lines at most, blank ones included: a summary line and a few more."""

MODULES = sorted(
    path.relative_to(REPO)
    for top in ("gazed", "robot_adapters")
    for path in (REPO / top).rglob("*.py")
)


@pytest.mark.parametrize("module", MODULES, ids=str)
def test_a_module_says_what_it_is_in_a_few_lines(module: Path) -> None:
    docstring = ast.get_docstring(ast.parse((REPO / module).read_text()), clean=False)
    assert docstring, f"{module}: no module docstring"
    lines = docstring.strip().splitlines()
    assert len(lines) <= MOST_LINES, (
        f"{module}: {len(lines)} lines; say what it is in at most {MOST_LINES} and move the "
        "rest to the doc that explains it (or to the class or function it is about)"
    )
