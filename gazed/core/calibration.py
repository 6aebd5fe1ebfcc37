"""The calibration check's summary: arithmetic over its frames.

Per target (the robot's eyes, the tablet's dot): its frames, those with gaze, the paper's
AOIs' hit rate and the median offset; then the hit rates again with the gaze corrected by
the adaptive detector's offset, estimated from these very frames as anchors. Pure: frames in,
numbers out; the caller builds the mappers and the calibrator (docs/calibration.md, "The summary").
"""

from __future__ import annotations

import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from gazed.core.adaptive import MIN_TABLET, AnchorKind, OffsetCalibrator, Targets, target_angles
from gazed.core.aoi import Aoi
from gazed.core.geometry import Vec3
from gazed.core.labels import GazeMapper

MIN_GAIN = 0.05
"""The correction "brings the hit rates up" when their mean rises by at least this (five
points): less is within what the frames' noise moves them."""


@dataclass(frozen=True, slots=True)
class CheckFrame:
    """One frame taken while the participant looked at a target."""

    t_us: int
    """Capture time on the frame clock."""
    yaw_raw: float | None
    """The model's raw yaw, degrees; None without gaze."""
    pitch_raw: float | None
    """The model's raw pitch, degrees; None without gaze."""
    eye_m: Vec3 | None = None
    """The eyes in the camera frame, when the estimator places them."""
    spread_deg: float | None = None
    """The larger of the heads' spreads (``gaze.max_spread_deg``), None when unknown."""


@dataclass(frozen=True, slots=True)
class CheckGeometry:
    """What turns a frame's raw angles into an offset from a target: the targets, the fixed
    eye position (None: each frame's own), and the signs of ``[gaze]``."""

    targets: Targets
    eye_m: Vec3 | None
    yaw_sign: int = 1
    pitch_sign: int = 1

    def signed(self, frame: CheckFrame) -> tuple[float, float, Vec3]:
        """The frame's signed (yaw, pitch) degrees and the eye they start from."""
        if frame.yaw_raw is None or frame.pitch_raw is None:
            raise ValueError("a frame without gaze has no direction")
        eye = self.eye_m if self.eye_m is not None else frame.eye_m
        if eye is None:
            raise ValueError("geometry.eye = 'face' needs the eye position of every frame")
        return self.yaw_sign * frame.yaw_raw, self.pitch_sign * frame.pitch_raw, eye

    def offset_deg(self, target: AnchorKind, frame: CheckFrame) -> tuple[float, float]:
        """The frame's signed gaze minus the target's direction, (yaw, pitch) degrees."""
        yaw, pitch, eye = self.signed(frame)
        face_yaw, face_pitch, tablet_yaw, tablet_pitch = target_angles(self.targets, eye)
        if target is AnchorKind.FACE:
            return yaw - face_yaw, pitch - face_pitch
        return yaw - tablet_yaw, pitch - tablet_pitch


@dataclass(frozen=True, slots=True)
class TargetResult:
    """The check's numbers for one target."""

    target: AnchorKind
    frames: int
    """Frames taken at the target."""
    gaze_frames: int
    """Of them, the frames with gaze (a face, angles, a spread under the gate)."""
    hit_rate: float | None
    """The share of the gaze frames the paper's AOIs label as the target; None without any."""
    offset_deg: tuple[float, float] | None
    """The median (yaw, pitch) of the signed gaze minus the target's direction, degrees."""
    corrected_hit_rate: float | None
    """The hit rate of the gaze corrected by the adaptive detector's offset."""

    def fields(self) -> dict[str, Any]:
        """As the control reply, the event and the recording carry it."""
        return {
            "frames": self.frames,
            "gaze_frames": self.gaze_frames,
            "hit_rate": self.hit_rate,
            "offset_deg": None if self.offset_deg is None else list(self.offset_deg),
            "corrected_hit_rate": self.corrected_hit_rate,
        }


@dataclass(frozen=True, slots=True)
class CalibrationSummary:
    """The whole check: both targets, the correction, and whether it helps."""

    face: TargetResult
    tablet: TargetResult
    correction_deg: tuple[float, float]
    """The adaptive detector's offset from these frames, (yaw, pitch) degrees: what a
    session seeded with them subtracts from the gaze on its first page; (0, 0) when it
    made no estimate."""
    gain: float | None
    """The mean corrected hit rate minus the mean hit rate, over the targets with gaze."""
    estimated: bool
    """Whether the adaptive detector estimated an offset at all: it needs
    :data:`~gazed.core.adaptive.MIN_TABLET` frames with gaze at the tablet, and with fewer
    the corrected rates are the paper's own, which says nothing about the correction."""

    @property
    def improves(self) -> bool:
        """Whether the correction brings the hit rates up by at least :data:`MIN_GAIN`."""
        return self.estimated and self.gain is not None and self.gain >= MIN_GAIN

    def fields(self) -> dict[str, Any]:
        """As the control reply, the event and the recording carry it (see :func:`describe`)."""
        return {
            "face": self.face.fields(),
            "tablet": self.tablet.fields(),
            "correction_deg": list(self.correction_deg),
            "estimated": self.estimated,
            "gain": self.gain,
            "improves": self.improves,
        }


def gaze_frames(frames: Sequence[CheckFrame], paper: GazeMapper) -> list[CheckFrame]:
    """The frames with gaze, as ``paper`` (a fresh mapper) sees them: the anchors."""
    return [f for f in frames if _label(paper, f) is not Aoi.NONE]


def summarize(
    face: Sequence[CheckFrame],
    tablet: Sequence[CheckFrame],
    *,
    geometry: CheckGeometry,
    paper: Callable[[], GazeMapper],
    calibrator: OffsetCalibrator,
) -> CalibrationSummary:
    """The check's summary. ``paper`` makes a fresh mapper of the paper's detector (no
    calibrator), one per target and labelling; ``calibrator`` is a fresh one for the
    participant, which is given the frames with gaze as explicit anchors."""
    anchors = {
        AnchorKind.FACE: gaze_frames(face, paper()),
        AnchorKind.TABLET: gaze_frames(tablet, paper()),
    }
    for kind, frames in anchors.items():
        for frame in frames:
            calibrator.anchor(kind, *geometry.signed(frame))
    # The estimate a session seeded with these anchors, and nothing else yet, makes when
    # its first page is shown.
    first_us = min((f.t_us for f in [*face, *tablet]), default=0)
    updates = calibrator.updates
    calibrator.shown(first_us)
    calibrator.before(first_us)
    correction = calibrator.offset_deg
    results = [
        _target(kind, frames, anchors[kind], geometry=geometry, paper=paper, correction=correction)
        for kind, frames in ((AnchorKind.FACE, face), (AnchorKind.TABLET, tablet))
    ]
    gains = [
        r.corrected_hit_rate - r.hit_rate
        for r in results
        if r.hit_rate is not None and r.corrected_hit_rate is not None
    ]
    gain = statistics.fmean(gains) if gains else None
    estimated = calibrator.updates > updates
    return CalibrationSummary(results[0], results[1], correction, gain, estimated)


def _target(
    kind: AnchorKind,
    frames: Sequence[CheckFrame],
    with_gaze: Sequence[CheckFrame],
    *,
    geometry: CheckGeometry,
    paper: Callable[[], GazeMapper],
    correction: tuple[float, float],
) -> TargetResult:
    hit = Aoi.FACE if kind is AnchorKind.FACE else Aoi.TABLET
    if not with_gaze:
        return TargetResult(kind, len(frames), 0, None, None, None)
    labelled = paper()
    hits = sum(_label(labelled, f) is hit for f in frames)
    offsets = [geometry.offset_deg(kind, f) for f in with_gaze]
    median = (
        statistics.median(o[0] for o in offsets),
        statistics.median(o[1] for o in offsets),
    )
    # The corrected gaze, sign * raw - offset, is the raw angle less sign * offset.
    yaw_off = geometry.yaw_sign * correction[0]
    pitch_off = geometry.pitch_sign * correction[1]
    corrected = paper()
    corrected_hits = sum(
        _label(corrected, f, yaw_off=yaw_off, pitch_off=pitch_off) is hit for f in frames
    )
    count = len(with_gaze)
    return TargetResult(kind, len(frames), count, hits / count, median, corrected_hits / count)


def _label(
    mapper: GazeMapper, frame: CheckFrame, *, yaw_off: float = 0.0, pitch_off: float = 0.0
) -> Aoi:
    yaw = None if frame.yaw_raw is None else frame.yaw_raw - yaw_off
    pitch = None if frame.pitch_raw is None else frame.pitch_raw - pitch_off
    return mapper(frame.t_us, yaw, pitch, frame.eye_m, frame.spread_deg).aoi


def describe(fields: Mapping[str, Any]) -> list[str]:
    """The readable summary of a check's fields (:meth:`CalibrationSummary.fields`, as a
    control reply or an event carries them), one line each."""
    lines = []
    for name in ("face", "tablet"):
        target = fields[name]
        head = f"{name:<7}{target['frames']:4d} frames, {target['gaze_frames']:4d} with gaze"
        if target["hit_rate"] is None:
            lines.append(f"{head}: no gaze, nothing to measure")
            continue
        yaw, pitch = target["offset_deg"]
        lines.append(
            f"{head}: hit rate {_percent(target['hit_rate'])} (paper's AOIs), "
            f"corrected {_percent(target['corrected_hit_rate'])}; median offset "
            f"yaw {_signed(yaw)} pitch {_signed(pitch)} deg"
        )
    yaw, pitch = fields["correction_deg"]
    gain = fields["gain"]
    if gain is not None and not fields["estimated"]:
        lines.append(
            f"the adaptive detector's correction: none, fewer than {MIN_TABLET} frames with "
            "gaze at the tablet are too few to estimate an offset"
        )
        return lines
    if gain is None:
        verdict = "no gaze at either target: check the camera and the participant's place"
    elif fields["improves"]:
        verdict = (
            f"it brings the hit rates up ({_signed(100 * gain)} points): "
            'detector.kind = "adaptive" helps this participant'
        )
    else:
        verdict = (
            f"it does not bring the hit rates up ({_signed(100 * gain)} points): "
            "the paper's detector does as well for this participant"
        )
    lines.append(
        f"the adaptive detector's correction: yaw {_signed(yaw)} pitch {_signed(pitch)} deg; "
        f"{verdict}"
    )
    lines.append("(corrected rates are measured on the frames the correction was learnt from)")
    return lines


def _percent(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:3.0f} %"


def _signed(value: float) -> str:
    """A signed number to one decimal, with no "-0.0" for what rounds to zero."""
    return f"{round(value, 1) + 0.0:+.1f}"
