"""The model files gazed uses: where each comes from, its licence and its sha256.

``gazed models fetch`` downloads what has a stable public address (YuNet, from the OpenCV
Zoo) and verifies it; the L2CS-Net weights are shared by their authors on Google Drive,
without a stable download address, so fetch says where to get them and how to convert
them. Nothing here runs at import or in the daemon: the daemon only loads local files.
"""

from __future__ import annotations

import os
import tempfile
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import structlog

from gazed.checksum import sha256_of
from gazed.errors import FetchError

log = structlog.get_logger("gazed.models")


@dataclass(frozen=True, slots=True)
class ModelFile:
    """One model file and where it comes from."""

    name: str
    filename: str
    url: str | None
    sha256: str | None
    licence: str
    how: str


MODELS = (
    ModelFile(
        name="yunet",
        filename="face_detection_yunet_2023mar.onnx",
        url=(
            "https://github.com/opencv/opencv_zoo/raw/main/models/face_detection_yunet/"
            "face_detection_yunet_2023mar.onnx"
        ),
        sha256="ebafce4e3c118d6554634be5c27ab333b4c047a9a8c3faf1d7cf93101c22f0f0",
        licence="MIT (OpenCV Zoo / libfacedetection)",
        how="downloaded by `gazed models fetch`",
    ),
    ModelFile(
        name="l2cs",
        filename="L2CSNet_gaze360.pkl",
        url=None,
        sha256=None,
        licence="MIT (L2CS-Net, Abdelrahman et al.)",
        how=(
            "download L2CSNet_gaze360.pkl from the Google Drive folder linked in the official "
            "L2CS-Net README (github.com/Ahmednull/L2CS-Net), then run "
            "`gazed export-l2cs L2CSNet_gaze360.pkl models/l2cs_gaze360.onnx`"
        ),
    ),
)

Opener = Callable[[str], BinaryIO]


def _open(url: str) -> BinaryIO:
    # The URLs are the registry's own https addresses, never user text.
    response: BinaryIO = urllib.request.urlopen(url, timeout=60)  # nosec B310
    return response


def fetch(
    folder: Path,
    names: Sequence[str] = (),
    *,
    opener: Opener = _open,
    urls: dict[str, str] | None = None,
) -> list[str]:
    """Download the named models (all by default) into ``folder`` and verify them.

    A file already there with the right sha256 is kept. Returns one line per model saying
    what was done (or, for files that cannot be downloaded, how to get them).
    """
    wanted = [m for m in MODELS if not names or m.name in names]
    unknown = set(names) - {m.name for m in MODELS}
    if unknown:
        raise FetchError(
            f"unknown model {sorted(unknown)[0]!r}; known: {', '.join(m.name for m in MODELS)}"
        )
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as why:
        raise FetchError(f"--dir {folder}: cannot be used as the models folder: {why}") from None
    lines = []
    for model in wanted:
        target = folder / model.filename
        url = (urls or {}).get(model.name, model.url)
        if url is None:
            lines.append(f"{model.name}: cannot be downloaded automatically: {model.how}")
            continue
        if target.is_file() and model.sha256 and sha256_of(target) == model.sha256:
            lines.append(f"{model.name}: {target} is present and verified")
            continue
        _download(url, target, model.sha256, opener)
        log.info("model downloaded", name=model.name, path=str(target))
        lines.append(f"{model.name}: downloaded {target}, sha256 verified")
    return lines


def _download(url: str, target: Path, sha256: str | None, opener: Opener) -> None:
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.")
    except OSError as why:
        raise FetchError(f"{target.parent}: cannot write there: {why.strerror}") from None
    try:
        with os.fdopen(fd, "wb") as out:
            try:
                with opener(url) as response:
                    for block in iter(lambda: response.read(1 << 20), b""):
                        out.write(block)
            except OSError as why:
                raise FetchError(f"{url}: download failed: {why}") from None
        actual = sha256_of(Path(tmp))
        if sha256 and actual != sha256:
            raise FetchError(f"{url}: sha256 is {actual}, expected {sha256}; the file was not kept")
        os.replace(tmp, target)
    finally:
        Path(tmp).unlink(missing_ok=True)
