"""``gazed analyze`` on frames anyone may have made: a JPEG claiming more pixels than a
camera has is never decoded, and every frame file not analysed is counted and said."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from gazed.record.reader import read_recording
from gazed.vision import images
from gazed.vision.images import Skip, jpeg_size, read_jpeg
from tests.support.cli import run_cli
from tests.support.live import hand_made
from tests.support.models import write_brightness_model

SHOWN = {"event": "shown", "page": 1, "t_us": 0, "transition_us": None, "deadline_us": None}


def _jpeg(width: int = 64, height: int = 48, *, progressive: bool = False) -> bytes:
    flags = [cv2.IMWRITE_JPEG_PROGRESSIVE, 1] if progressive else []
    ok, data = cv2.imencode(".jpg", np.full((height, width, 3), 200, np.uint8), flags)
    assert ok
    return bytes(data.tobytes())


def _claiming(width: int, height: int) -> bytes:
    """A small JPEG whose frame header claims ``width`` x ``height``: 1 KB that a decoder
    would take width x height x 3 bytes for."""
    data = bytearray(_jpeg())
    at = data.index(b"\xff\xc0")
    data[at + 5 : at + 9] = height.to_bytes(2, "big") + width.to_bytes(2, "big")
    return bytes(data)


def _with_frames(tmp_path: Path, files: dict[str, bytes]) -> Path:
    """A recording of six frames (seq 1 to 6) whose ``frames/`` holds ``files``."""
    frames = [
        ("frame", {"t_us": 100_000 * seq, "seq": seq, "yaw_raw": 0.0, "pitch_raw": 0.0})
        for seq in range(1, 7)
    ]
    recording = hand_made(
        tmp_path / "recs", "kept", [("page", SHOWN), *frames], overrides=("face.detector='none'",)
    )
    (recording.folder / "frames").mkdir()
    for name, data in files.items():
        (recording.folder / "frames" / name).write_bytes(data)
    return recording.folder


def _model(tmp_path: Path) -> str:
    return f"model.path={json.dumps(str(write_brightness_model(tmp_path / 'model.onnx')))}"


def test_analyze_counts_and_reports_the_frames_it_skips(tmp_path: Path) -> None:
    folder = _with_frames(
        tmp_path,
        {
            "00000001.jpg": _jpeg(),
            "00000002.jpg": _claiming(16000, 16000),
            "00000003.jpg": b"\xff\xd8 garbage, no JPEG",
            "00000004.jpg": _jpeg()[:40],  # cut before its frame header
            "00000005.jpg": _jpeg(),
            "00000099.jpg": _jpeg(),  # no frame record has seq 99
            "notes.jpg": _jpeg(),
        },
    )
    result = run_cli("analyze", folder, "--out", tmp_path / "out", "--set", _model(tmp_path))
    assert result.code == 0, result.err
    assert result.out.splitlines()[1] == (
        "5 frame files skipped: 1 too large (allowed: at most 4096x4096 pixels and 48 MiB), "
        "2 not a JPEG that decodes, 2 with no frame record"
    )
    (made,) = (tmp_path / "out").iterdir()
    analysed = read_recording(made)
    assert [f.t_us for f in analysed.frames()] == [100_000, 500_000]
    assert analysed.meta["frames_skipped"] == {"too_large": 1, "undecodable": 2, "unrecorded": 2}


def test_a_jpeg_claiming_too_many_pixels_is_never_decoded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def never(*_: Any) -> None:
        raise AssertionError("decoded")

    monkeypatch.setattr(cv2, "imdecode", never)
    for width, height in ((16000, 16000), (4097, 4096), (65535, 1024)):
        path = tmp_path / f"{width}x{height}.jpg"
        path.write_bytes(_claiming(width, height))
        assert read_jpeg(path) is Skip.TOO_LARGE
    huge = tmp_path / "huge.jpg"
    with huge.open("wb") as stream:  # a file larger than any camera's frame
        stream.truncate(images.MAX_BYTES + 1)
    assert read_jpeg(huge) is Skip.TOO_LARGE


def test_a_frame_within_the_cap_decodes_as_before(tmp_path: Path) -> None:
    path = tmp_path / "frame.jpg"
    path.write_bytes(_jpeg(640, 480, progressive=True))
    image = read_jpeg(path)
    assert isinstance(image, np.ndarray)
    assert image.shape == (480, 640, 3)


@pytest.mark.parametrize(
    ("data", "size"),
    [
        (_jpeg(64, 48), (64, 48)),
        (_jpeg(4096, 8, progressive=True), (4096, 8)),
        (_jpeg()[:2] + b"\xff\xff" + _jpeg()[2:], (64, 48)),  # fill bytes before a marker
        (b"\x89PNG\r\n\x1a\n", None),
        (b"\xff\xd8\xff\xda\x00\x02", None),  # a scan before any frame header
        (b"\xff\xd8\xff\xe0\x00", None),
        (b"", None),
    ],
)
def test_jpeg_size_reads_the_frame_header_or_says_none(
    data: bytes, size: tuple[int, int] | None
) -> None:
    assert jpeg_size(data) == size


def test_a_video_larger_than_the_cap_is_refused_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gazed.study import analyze

    # A real video over 4096x4096 is slow to make: the cap is lowered to below this one's.
    monkeypatch.setattr(analyze, "MAX_PIXELS", 64 * 48 - 1)
    folder = _with_frames(tmp_path, {})
    video = tmp_path / "session.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (64, 48))
    writer.write(np.full((48, 64, 3), 100, np.uint8))
    writer.release()
    out = tmp_path / "out"
    result = run_cli(
        "analyze", video, "--pages-from", folder, "--out", out, "--set", _model(tmp_path)
    )
    assert result.code == 2
    assert "Traceback" not in result.err
    assert result.err.splitlines()[-1] == (
        f"gazed analyze: {video}: frames of 64x48 pixels; allowed: at most 3071 pixels (55x55)"
    )
