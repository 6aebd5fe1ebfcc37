"""The import contracts of pyproject.toml hold for the tree, and catch a planted violation."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.paths import REPO

pytest.importorskip("importlinter", reason="lint-imports comes with the dev extra")


LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    """``lint-imports`` over the packages under ``root``, with its pyproject.toml's contracts."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=root,
        env=env,
    )


def test_the_tree_keeps_every_contract() -> None:
    done = lint_imports(REPO)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "BROKEN" not in done.stdout


@pytest.mark.parametrize(
    ("module", "planted", "contract"),
    [
        ("gazed/core/aoi.py", "from gazed.config import Config", "the core is pure"),
        ("gazed/core/detector.py", "import gazed.errors", "the core is pure"),
        (
            "gazed/service/bus/events.py",
            "import gazed.study.replay",
            "layers import only downwards",
        ),
        ("gazed/vision/faces.py", "import gazed.record.trace", "layers import only downwards"),
        ("gazed/config/__init__.py", "import gazed.vision.faces", "layers import only downwards"),
        ("robot_adapters/base.py", "import gazed.errors", "robot adapters import nothing"),
    ],
)
def test_a_planted_violation_fails(
    tmp_path: Path, module: str, planted: str, contract: str
) -> None:
    for package in ("gazed", "robot_adapters"):
        shutil.copytree(
            REPO / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / module
    target.write_text(target.read_text(encoding="utf-8") + f"\n{planted}  # planted\n")
    done = lint_imports(tmp_path)
    assert done.returncode == 1, done.stdout + done.stderr
    assert f"{contract}" in done.stdout
    assert "BROKEN" in done.stdout
    dotted = module.removesuffix(".py").removesuffix("/__init__").replace("/", ".")
    assert f"{dotted} ->" in done.stdout, done.stdout


def test_importing_the_core_loads_nothing_of_gazed_outside_it() -> None:
    """What the contracts say of imports holds at run time too: the package's public API
    loads the configuration only when it is asked for."""
    probe = (
        "import json, sys, gazed.core.aoi, gazed.core.pages, gazed.core.labels; "
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith('gazed'))))"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    )
    loaded = json.loads(done.stdout)
    assert [m for m in loaded if m != "gazed" and not m.startswith("gazed.core")] == []


def test_the_public_api_names_resolve() -> None:
    import gazed

    for name in gazed.__all__:
        assert getattr(gazed, name) is not None, name
    assert gazed.Mode("button") is gazed.Mode.BUTTON
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        _ = gazed.nothing
