"""`gazed models fetch` against a real HTTP server on loopback."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import threading
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from gazed.errors import FetchError
from gazed.modeltools import fetch as models
from gazed.modeltools.fetch import fetch
from tests.support.cli import run_cli


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:
        pass


@pytest.fixture
def server(tmp_path: Path) -> Iterator[str]:
    root = tmp_path / "served"
    root.mkdir()
    handler = functools.partial(_Quiet, directory=str(root))
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(timeout=5)


def _serve(tmp_path: Path, data: bytes) -> str:
    (tmp_path / "served" / "yunet.onnx").write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def test_fetch_downloads_and_verifies(
    tmp_path: Path, server: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    digest = _serve(tmp_path, b"model bytes")
    yunet = models.MODELS[0]
    served = dataclasses.replace(yunet, sha256=digest)
    monkeypatch.setattr(models, "MODELS", (served, models.MODELS[1]))
    target = tmp_path / "models"
    lines = fetch(target, ["yunet"], urls={"yunet": f"{server}/yunet.onnx"})
    assert lines == [f"yunet: downloaded {target / yunet.filename}, sha256 verified"]
    assert (target / yunet.filename).read_bytes() == b"model bytes"
    again = fetch(target, ["yunet"], urls={"yunet": f"{server}/yunet.onnx"})
    assert again == [f"yunet: {target / yunet.filename} is present and verified"]


def test_a_wrong_checksum_keeps_nothing(tmp_path: Path, server: str) -> None:
    _serve(tmp_path, b"tampered")
    target = tmp_path / "models"
    with pytest.raises(FetchError, match=r"sha256 is .* expected ebafce4e"):
        fetch(target, ["yunet"], urls={"yunet": f"{server}/yunet.onnx"})
    assert list(target.iterdir()) == []


def test_a_failed_download_is_one_error(tmp_path: Path, server: str) -> None:
    with pytest.raises(FetchError, match="download failed"):
        fetch(tmp_path / "m", ["yunet"], urls={"yunet": f"{server}/missing.onnx"})


def test_the_l2cs_weights_come_with_instructions(tmp_path: Path) -> None:
    (line,) = fetch(tmp_path, ["l2cs"])
    assert "cannot be downloaded automatically" in line
    assert "gazed export-l2cs L2CSNet_gaze360.pkl" in line
    with pytest.raises(FetchError, match="unknown model 'resnet'"):
        fetch(tmp_path, ["resnet"])


def test_a_file_as_the_folder_is_one_error(tmp_path: Path) -> None:
    blocker = tmp_path / "models"
    blocker.write_text("a file")
    result = run_cli("models", "fetch", "--dir", blocker)
    assert result.code == 2
    assert "cannot be used as the models folder" in result.err


def test_the_command(tmp_path: Path) -> None:
    result = run_cli("models", "fetch", "--dir", tmp_path, "l2cs")
    assert result.code == 0
    assert "Google Drive" in result.out
    assert run_cli("models", "fetch", "--dir", tmp_path, "nope").code == 2
