"""What a new user reads: the README's commands, the normative algorithm, the configs."""

from __future__ import annotations

import pytest

from tests.conftest import REPO, SHARED


def test_readme_starts_with_exactly_two_commands() -> None:
    text = (REPO / "README.md").read_text()
    lines = text.splitlines()
    assert lines[0] == "# gazed"
    first_block = text.split("```")[1].strip().splitlines()
    assert len(first_block) == 2
    assert "'.[pepper]'" in first_block[0]
    assert "gazed demo" in first_block[0]
    assert "pytest" in first_block[1]


def test_the_projects_algorithm_is_the_design_notes_copy() -> None:
    shared = SHARED / "docs" / "algorithm.md"
    if not shared.exists():
        pytest.skip(f"no design notes at {shared}")
    assert (REPO / "docs" / "algorithm.md").read_text() == shared.read_text()


def test_the_image_installs_the_way_the_readme_does() -> None:
    dockerfile = (REPO / "Dockerfile").read_text()
    first = (REPO / "README.md").read_text().split("```")[1].strip().splitlines()[0]
    assert "pip install '.[pepper]'" in dockerfile
    assert "pip install '.[pepper]'" in first
    assert 'CMD ["gazed", "demo"' in dockerfile
