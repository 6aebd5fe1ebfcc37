"""The descriptor budget (gazed/service/descriptors.py): every listener's cap and a
reserve fit under RLIMIT_NOFILE, or gazed says so in one line and does not start."""

from __future__ import annotations

import resource
import subprocess
import sys

from gazed.config import load_config
from gazed.service.descriptors import budget
from tests.support.paths import REPO
from tests.support.scripts import run_result


def _hard_limit(limit: int) -> None:
    resource.setrlimit(resource.RLIMIT_NOFILE, (limit, limit))


def test_a_hard_limit_below_the_budget_is_one_line_and_no_start() -> None:
    needed = sum(budget(load_config()).values())
    done = subprocess.run(
        [sys.executable, "-m", "gazed", "run"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
        preexec_fn=lambda: _hard_limit(needed - 1),
        check=False,
    )
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert f"gazed needs {needed} (pages 160, control 192, reserve 256, console 96)" in line
    assert f"RLIMIT_NOFILE allows {needed - 1}" in line
    assert "LimitNOFILE=" in line


_RAISED = """
import json, resource
from gazed.config import load_config
from gazed.service.descriptors import budget, ensure_budget
resource.setrlimit(resource.RLIMIT_NOFILE, (300, 8192))
now = ensure_budget(load_config())
soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
needed = sum(budget(load_config()).values())
print("RESULT", json.dumps({"now": now, "soft": soft, "needed": needed}))
"""


def test_a_soft_limit_below_the_budget_is_raised_to_it() -> None:
    result = run_result(_RAISED)
    assert result["now"] == result["soft"] == result["needed"]
