"""The core's processors as a configuration describes them.

The core (:mod:`gazed.core`) takes plain numbers and never reads a :class:`Config`; these
functions are the one place that turns configuration sections into its constructors'
arguments, for the live session, replays, simulations, tuning and the benchmarks alike.
"""

from __future__ import annotations

from collections.abc import Sequence

from gazed.config import Config
from gazed.core.adaptive import OffsetCalibrator, Targets
from gazed.core.detector import StateDetector
from gazed.core.geometry import PlaneProjector
from gazed.core.labels import GazeMapper
from gazed.core.pages import Mode, OfflineScenario, PageSequence
from gazed.core.smoothing import GazeSmoother
from gazed.core.timebase import to_us


def calibrator(config: Config) -> OffsetCalibrator | None:
    """A fresh offset calibrator for one session with ``detector.kind = "adaptive"``, None
    for the paper's detector. Give the same one to :func:`gaze_mapper` and
    :func:`page_sequence` (or :func:`offline_scenario`), and tell it the robot's speech."""
    if config.detector.kind != "adaptive":
        return None
    geometry = config.geometry
    eye = geometry.eye_position_m if geometry.eye == "fixed" else None
    return OffsetCalibrator(config.adaptive.params(), anchor_targets(config), eye)


def anchor_targets(config: Config) -> Targets:
    """Where an anchor's participant looks, in the camera frame: the centres of the face
    and tablet AOIs (the adaptive detector's targets, and the calibration check's)."""
    pose = config.geometry.pose()

    return Targets(
        face_m=pose.to_camera(*config.aoi.face.centre),
        tablet_m=pose.to_camera(*config.aoi.tablet.centre),
    )


def gaze_mapper(config: Config, calibrator: OffsetCalibrator | None = None) -> GazeMapper:
    """The mapper the configuration describes (with ``geometry.eye = "face"`` every frame
    must bring its own eye position), correcting gaze by ``calibrator``'s offset if given."""
    geometry = config.geometry
    return GazeMapper(
        smoother=GazeSmoother(config.smoothing.window, to_us(config.smoothing.max_gap_s)),
        projector=PlaneProjector(geometry.pose()),
        aois=config.aoi.mapping(),
        eye_m=geometry.eye_position_m if geometry.eye == "fixed" else None,
        yaw_sign=config.gaze.yaw_sign,
        pitch_sign=config.gaze.pitch_sign,
        max_spread_deg=config.gaze.max_spread_deg,
        calibrator=calibrator,
    )


def page_sequence(
    config: Config,
    pages: int,
    *,
    mode: Mode = Mode.GAZE,
    timeouts_us: int | Sequence[int] | None = None,
    calibrator: OffsetCalibrator | None = None,
) -> PageSequence:
    """``pages`` pages with the configuration's detector, and its timeout unless the pages
    have their own (``timeouts_us``, one per page); ``calibrator`` hears of every page."""
    return PageSequence(
        pages,
        StateDetector(config.detector.params()),
        to_us(config.scenario.timeout_s) if timeouts_us is None else timeouts_us,
        mode,
        calibrator,
    )


def offline_scenario(
    config: Config,
    pages: int,
    gaps_us: Sequence[int],
    first_show_us: int,
    *,
    mode: Mode = Mode.GAZE,
    timeouts_us: Sequence[int] | None = None,
    calibrator: OffsetCalibrator | None = None,
) -> OfflineScenario:
    """A replay's or a simulation's page sequence (see :func:`page_sequence`)."""
    sequence = page_sequence(
        config, pages, mode=mode, timeouts_us=timeouts_us, calibrator=calibrator
    )
    return OfflineScenario(sequence, gaps_us, first_show_us)
