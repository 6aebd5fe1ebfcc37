"""What a new user reads: the README's commands, the normative algorithm, the configs."""

from __future__ import annotations

import pytest

from tests.support.paths import REPO, SHARED


def test_readme_starts_with_exactly_two_commands() -> None:
    text = (REPO / "README.md").read_text()
    lines = text.splitlines()
    assert lines[0] == "# gazed"
    first_block = text.split("```")[1].strip().splitlines()
    assert len(first_block) == 2
    assert "'.[pepper]'" in first_block[0]
    assert "gazed demo" in first_block[0]
    assert "pytest" in first_block[1]


def _paragraphs(text: str) -> list[str]:
    return [" ".join(block.split()) for block in text.split("\n\n")]


def test_the_projects_algorithm_is_the_design_notes_copy() -> None:
    """Word for word, but for the opening paragraph: the design notes point at the paper's
    file beside them, the project cites it by its title; the project's own sections (the
    adaptive detector) follow the copy."""
    shared = SHARED / "docs" / "algorithm.md"
    if not shared.exists():
        pytest.skip(f"no design notes at {shared}")
    ours, theirs = (
        _paragraphs((REPO / "docs" / "algorithm.md").read_text()),
        _paragraphs(shared.read_text()),
    )
    assert ours[len(theirs)].startswith("## 11. The adaptive detector")
    ours = ours[: len(theirs)]
    differ = [i for i, (a, b) in enumerate(zip(ours, theirs, strict=True)) if a != b]
    assert differ == [1], differ
    assert "Gaze-Aware Task Progression Detection Framework" in ours[1]
    assert (
        ours[1].replace(
            '"Gaze-Aware Task Progression Detection Framework for Human-Robot Interaction Using '
            'RGB Cameras" (Cheng, Hindriks, Belopolsky, IEEE RA-L 2026; sections',
            "in `../seeds/000_d1cf17c9a4f3baff.txt` (sections",
        )
        == theirs[1]
    )


def test_no_doc_points_outside_the_repository() -> None:
    for doc in [REPO / "README.md", *(REPO / "docs").glob("*.md"), REPO / "models" / "README.md"]:
        assert "../" not in doc.read_text(), doc


def test_the_image_installs_the_way_the_readme_does() -> None:
    dockerfile = (REPO / "Dockerfile").read_text()
    first = (REPO / "README.md").read_text().split("```")[1].strip().splitlines()[0]
    assert "pip install '.[pepper]'" in dockerfile
    assert "pip install '.[pepper]'" in first
    assert 'CMD ["gazed", "demo"' in dockerfile


def test_the_images_run_command_publishes_its_ports_on_this_machine_only() -> None:
    # A bare `-p 8080:8080` publishes on every address of the host: the console and the
    # control socket to the network.
    readme = (REPO / "README.md").read_text()
    dockerfile = (REPO / "Dockerfile").read_text()
    runs = [
        line.strip(" #")
        for text in (readme, dockerfile)
        for line in text.splitlines()
        if "docker run" in line and " -p " in line
    ]
    assert len(runs) == 2, runs
    assert runs[0].split("&& ")[-1] == runs[1]  # the README's line is the Dockerfile's
    published = [part for run in runs for part in run.split(" -p ")[1:]]
    assert len(published) == 8
    assert all(part.startswith("127.0.0.1:") for part in published), published
