"""How a session's or a calibration check's recording starts: its id, its ``meta.json``,
its folder checked for room, and its ``start`` record (docs/recording.md)."""

from __future__ import annotations

import re
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import gazed
from gazed.config import Config, to_toml
from gazed.core.pages import Mode
from gazed.record import schema
from gazed.record.writer import Recorder, check_room
from gazed.service.host_clock import HostClock
from gazed.service.scenario_folder import ScenarioFolder


def new_id(participant: str, kind: str) -> str:
    """A session's (or a check's) id: now in UTC to the microsecond, the participant as a
    folder's name may hold it, and ``kind`` (the condition, or ``calibration``)."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", participant) or "anonymous"
    return f"{stamp}-{name}-{kind}"


class RecordingStart:
    """What every recording of this daemon starts with: the configuration, the scenario,
    the model (its digest) and the provider that runs it."""

    def __init__(
        self,
        config: Config,
        scenario: ScenarioFolder,
        host: HostClock,
        *,
        provider: str,
        model_sha256: str,
    ) -> None:
        self._config = config
        self._scenario = scenario
        self._host = host
        self._provider = provider
        self._model_sha256 = model_sha256

    def open(
        self, root: Path, name: str, participant: str, mode: Mode, meta: dict[str, Any]
    ) -> Recorder | None:
        """A new recording ``root/name`` with its start record (a session's or a check's:
        ``meta`` says which), None when recording is off (``recording.dir`` empty); a
        folder without room or not writable is an :class:`~gazed.errors.OutputError`."""
        config = self._config
        if not config.recording.dir:
            return None
        check_room(root, config.recording.min_free_mb)
        recorder = Recorder.create(
            root, name, config_toml=to_toml(config), meta=meta, frames=config.recording.frames
        )
        recorder.write(
            schema.start(
                config,
                session=name,
                participant=participant,
                condition=mode,
                timeouts_us=self._scenario.timeouts_us(config.scenario.timeout_s),
                host_us=self._host.now_us(),
            )
        )
        return recorder

    def meta(self, session_id: str, participant: str, mode: Mode) -> dict[str, Any]:
        """A recording's ``meta.json``: who, what, with which model and scenario."""
        config = self._config
        scenario = self._scenario
        return {
            "session": session_id,
            "participant": participant,
            "condition": mode.value,
            "gazed_version": gazed.__version__,
            "started_utc": datetime.now(UTC).isoformat(),
            "model": (
                {"path": config.model.path, "sha256": self._model_sha256}
                if self._model_sha256
                else None
            ),
            "provider": self._provider,
            "robot": {"adapter": config.robot.adapter, "url": config.robot.url},
            "scenario": {
                "title": scenario.title,
                "root": str(scenario.root),
                "pages": [
                    {"page": p.number, "file": p.file, "url": p.url, "say": p.say}
                    for p in scenario.pages
                ],
            },
        }
