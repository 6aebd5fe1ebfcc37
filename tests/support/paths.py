"""Where the repository, the design notes and the shared test assets are."""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("GAZED_SHARED", REPO.parent / "shared"))
ASSETS = Path(os.environ.get("GAZED_TEST_ASSETS", SHARED / "assets"))

_CLIP = (
    "a real video of seven people facing the camera, from the MIT-licensed MobileGaze "
    "repository's demo assets{size}; the tests count its frames and faces, so another video "
    "will not do: copy it from the shared assets (../shared/assets on the project's machines "
    "and in CI) into {folder}"
)
KNOWN_ASSETS = {
    "face_detection_yunet.onnx": (
        "the YuNet face model, OpenCV Zoo's face_detection_yunet_2023mar.onnx under a shorter "
        "name: `gazed models fetch yunet` downloads and verifies it into models/, where the "
        "tests find it too"
    ),
    "faces_classroom_1280x720.mp4": _CLIP.replace("{size}", " (13 s, 1280x720 at 25 fps)"),
    "faces_classroom_640x480.mp4": _CLIP.replace(
        "{size}", " (its 4:3 centre crop, 640x480 at 10 fps, 132 frames)"
    ),
}
"""Each shared asset the tests use: what it is and how to provide it (``{folder}``: where the
tests look)."""
FETCHED = {"face_detection_yunet.onnx": "face_detection_yunet_2023mar.onnx"}
"""The assets that `gazed models fetch` also brings, by the name it gives them in models/."""


def asset(name: str) -> Path:
    """A file of the shared test assets; the test is skipped when it is absent, saying what
    the file is, where it was looked for and how to provide it."""
    path = ASSETS / name
    if not path.is_file() and name in FETCHED:
        path = REPO / "models" / FETCHED[name]
    if not path.is_file():
        what = KNOWN_ASSETS.get(name, "a shared test asset: copy it into {folder}")
        pytest.skip(
            f"test asset {name} not found in {ASSETS} (the tests look in $GAZED_TEST_ASSETS, "
            f"else $GAZED_SHARED/assets, else ../shared/assets beside the clone); it is "
            f"{what.format(folder=ASSETS)}, or set GAZED_TEST_ASSETS to a folder that holds it"
        )
    return path


@contextlib.contextmanager
def usual_umask() -> Iterator[None]:
    """Run with the umask most desktops have (``022``): what gazed keeps private it must
    make private itself."""
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def file_mode(path: Path) -> int:
    """The permission bits of ``path`` (``0o600``, say)."""
    return stat.S_IMODE(path.stat().st_mode)


def modes(root: Path) -> dict[Path, int]:
    """The permission bits of ``root`` and of everything under it."""
    return {p: file_mode(p) for p in (root, *root.rglob("*"))}
