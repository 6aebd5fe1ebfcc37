"""docs/architecture.md stays true: every module is placed in its index, and nothing gone is."""

from __future__ import annotations

import re

from tests.support.paths import REPO

PACKAGES = ("gazed", "robot_adapters")


def _modules() -> dict[str, set[str]]:
    """Every package of the distribution and its modules' names (``__init__`` aside)."""
    found: dict[str, set[str]] = {}
    for top in PACKAGES:
        for init in sorted((REPO / top).rglob("__init__.py")):
            package = init.parent
            dotted = ".".join(package.relative_to(REPO).parts)
            found[dotted] = {
                path.stem for path in package.glob("*.py") if path.name != "__init__.py"
            }
    return found


def _index(text: str) -> dict[str, set[str]]:
    """The "Every module" table of ``text``: a package per row, its modules as the row's
    backticked names that come before each gloss."""
    section = text.split("## Every module", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, set[str]] = {}
    for line in section.splitlines():
        cells = line.split("|")
        if len(cells) < 4 or not cells[1].strip().startswith("`"):
            continue
        package = cells[1].strip().strip("`")
        # A module is a backticked name at the start of the cell or after ", ", not one
        # inside a gloss's parentheses.
        listed = re.sub(r"\([^)]*\)", "", cells[2])
        rows[package] = set(re.findall(r"(?:^|,)\s*`([A-Za-z_][\w]*)`", listed))
    return rows


def test_every_module_is_placed_in_the_architecture_doc() -> None:
    modules = _modules()
    index = _index((REPO / "docs" / "architecture.md").read_text())
    unplaced = {p: sorted(m - index.get(p, set())) for p, m in modules.items()}
    gone = {p: sorted(m - modules.get(p, set())) for p, m in index.items()}
    assert not {p: m for p, m in unplaced.items() if m}, "add them to docs/architecture.md"
    assert not {p: m for p, m in gone.items() if m}, "they are no longer in the tree"
    assert sorted(index) == sorted(modules), "one row per package"


def test_the_index_takes_module_names_not_those_a_gloss_mentions() -> None:
    text = (
        "## Every module\n\n| package | its modules |\n|---|---|\n"
        "| `gazed.x` | `a` (see `b`, `gazed.y`), `c`, `d` (`e`) |\n\n## Tests\n| `z` | `q` |\n"
    )
    assert _index(text) == {"gazed.x": {"a", "c", "d"}}
