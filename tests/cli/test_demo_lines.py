"""The lines ``gazed demo`` ends with: each count of frames explained only when it is not 0."""

from __future__ import annotations

from gazed.cli.demo import frames_line
from tests.support import events


def test_a_count_of_0_comes_without_its_explanation() -> None:
    assert frames_line(events.health(frames_in=120)) == (
        "frames: 120 from the robot's camera, 0 rejected, 0 skipped"
    )


def test_counts_above_0_say_why() -> None:
    line = frames_line(events.health(frames_in=120, frames_rejected=2, frames_skipped=5))
    assert line == (
        "frames: 120 from the robot's camera, 2 rejected (a repeated capture time: the mock's "
        "camera under load), 5 skipped (inference was busy with the one before)"
    )
