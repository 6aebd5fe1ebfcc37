"""The adaptive detector's per-participant gaze offset (algorithm.md, 11).

An appearance-based gaze model's error is mostly a constant per person. The robot gives
anchors for free: while it speaks between pages people mostly look at its face, and just
after a page appears they mostly read the tablet. :class:`OffsetCalibrator` collects those
frames, and at every page show estimates the participant's offset with a small mixture
model (each anchor explained by the face, the tablet, or neither), seeded from the anchors
themselves; the gaze of that page is corrected by it before smoothing, and the paper's
detector decides on the corrected gaze. It knows nothing before the first anchors, so it
starts as the paper's detector.

Pure and deterministic: it sees frames, speech intervals, page shows and advances in the
order the caller gives them, and every decision depends only on capture times, so a
replay of a recording, in the recorded order, redoes what the live run did.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from gazed.core.geometry import Vec3, gaze_angles

# The mixture's weights (face, tablet, neither) for each kind of anchor: a speech anchor
# is mostly a look at the face, a page anchor mostly reading; both admit the other target,
# which keeps a participant who reads on while the robot speaks from pulling the offset.
PRIORS = {"face": (0.6, 0.3, 0.1), "tablet": (0.2, 0.7, 0.1)}
OUTLIER_SIGMAS = 3.0
"""An anchor further than this many sigmas from both targets is explained by neither."""
ITERATIONS = 10
"""EM steps from each start."""
PENDING = 4096
"""Frames kept until the next page show sorts them, the most recent: two minutes at 30 Hz
(a page on screen longer than that loses its tablet anchors)."""


class AnchorKind(StrEnum):
    """Where an anchor frame's participant most likely looked."""

    FACE = "face"
    TABLET = "tablet"


@dataclass(frozen=True, slots=True)
class AdaptiveParams:
    """The adaptive detector's own parameters; durations in integer microseconds."""

    face_lag_us: int = 300_000
    """A frame during speech is a face anchor from this long after the speech starts."""
    tablet_from_us: int = 500_000
    """A page frame is a tablet anchor from this long after the page is shown..."""
    tablet_span_us: int = 2_500_000
    """...for this long (and never after the page advanced)."""
    sigma_deg: float = 8.0
    """How far one person's gaze at a target scatters around it, degrees."""
    prior_frames: float = 10.0
    """Pseudo-anchors at zero offset: few anchors move the offset little."""
    pool: int = 150
    """Anchors kept of each kind, the most recent."""
    max_offset_deg: float = 25.0
    """The largest correction, per angle, degrees."""

    def __post_init__(self) -> None:
        if min(self.face_lag_us, self.tablet_from_us) < 0 or self.tablet_span_us <= 0:
            raise ValueError("adaptive lags must be >= 0 and the tablet span > 0")
        if not (self.sigma_deg > 0 and self.prior_frames >= 0 and self.max_offset_deg >= 0):
            raise ValueError("adaptive sigma_deg must be > 0, prior_frames and max_offset >= 0")
        if self.pool < 1:
            raise ValueError("adaptive pool must be >= 1")


@dataclass(frozen=True, slots=True)
class Targets:
    """The two anchor targets in the camera frame, metres: the centres of the face and
    tablet AOIs."""

    face_m: Vec3
    tablet_m: Vec3


Residual = tuple[float, float, float, float]
"""An anchor's gaze minus the face target and minus the tablet target: (yaw, pitch) each,
degrees."""


class OffsetCalibrator:
    """Estimates one participant's gaze offset from the session's anchors.

    Call :meth:`say` for every speech interval (at the latest before the page after it is
    shown), :meth:`shown` and :meth:`advanced` as pages come and go (the page sequence
    does), and per frame with gaze :meth:`before` and then :meth:`observe`, in processing
    order. :attr:`offset_deg` is the correction to subtract from the signed gaze.
    """

    __slots__ = (
        "_due_us",
        "_face",
        "_fixed",
        "_pages",
        "_pending",
        "_says",
        "_tablet",
        "_targets",
        "offset_deg",
        "params",
        "updates",
    )

    def __init__(self, params: AdaptiveParams, targets: Targets, eye_m: Vec3 | None) -> None:
        self.params = params
        self._targets = targets
        # With a fixed eye position the targets' directions never change.
        self._fixed = None if eye_m is None else _target_angles(targets, eye_m)
        self._face: deque[Residual] = deque(maxlen=params.pool)
        self._tablet: deque[Residual] = deque(maxlen=params.pool)
        self._pending: deque[tuple[int, Residual]] = deque(maxlen=PENDING)
        self._says: list[tuple[int, int]] = []
        self._pages: list[tuple[int, int | None]] = []
        """The pages shown since the last estimate: (shown, advanced or None)."""
        self._due_us: int | None = None
        self.offset_deg = (0.0, 0.0)
        """(yaw, pitch) degrees, in the signed gaze's frame."""
        self.updates = 0
        """How many estimates were made (one per page show with anchors)."""

    # --- what the session tells it ------------------------------------------------------

    def say(self, start_us: int, end_us: int) -> None:
        """The robot spoke during ``[start_us, end_us)``."""
        if end_us > start_us:
            self._says.append((start_us, end_us))

    def shown(self, t_us: int) -> None:
        """A page was shown at ``t_us``: the offset is re-estimated before the first frame
        captured at or after it."""
        self._pages.append((t_us, None))
        self._due_us = t_us

    def advanced(self, t_us: int) -> None:
        """The newest page advanced at ``t_us``."""
        if self._pages:
            self._pages[-1] = (self._pages[-1][0], t_us)

    def anchor(self, kind: AnchorKind, yaw_deg: float, pitch_deg: float, eye_m: Vec3) -> None:
        """An explicit anchor (the calibration check): signed gaze while looking at a target."""
        pool = self._face if kind is AnchorKind.FACE else self._tablet
        pool.append(self._residual(yaw_deg, pitch_deg, eye_m))

    # --- per frame ------------------------------------------------------------------------

    def before(self, t_us: int) -> None:
        """Re-estimate, if a page was shown at or before ``t_us`` since the last estimate."""
        due = self._due_us
        if due is not None and t_us >= due:
            self._due_us = None
            self._classify(due)
            self._estimate()

    def observe(self, t_us: int, yaw_deg: float, pitch_deg: float, eye_m: Vec3) -> None:
        """A frame with gaze (signed, uncorrected degrees) captured at ``t_us``. What kind of
        anchor it is, if any, is decided by its time alone at the next estimate, when the
        page it fell in has advanced and the speech around it is known."""
        self._pending.append((t_us, self._residual(yaw_deg, pitch_deg, eye_m)))

    # --- the estimate ---------------------------------------------------------------------

    def _residual(self, yaw_deg: float, pitch_deg: float, eye_m: Vec3) -> Residual:
        fy, fp, ty, tp = self._fixed or _target_angles(self._targets, eye_m)
        return (yaw_deg - fy, pitch_deg - fp, yaw_deg - ty, pitch_deg - tp)

    def _classify(self, shown_us: int) -> None:
        """Sort the frames captured before the show at ``shown_us`` into the pools, by time:
        a frame on a page (shown <= t < advanced) is a tablet anchor inside the page's
        tablet window; a frame between pages is a face anchor while the robot speaks."""
        p = self.params
        kept: deque[tuple[int, Residual]] = deque(maxlen=PENDING)
        for t_us, residual in self._pending:
            if t_us >= shown_us:
                kept.append((t_us, residual))
                continue
            page = next((s for s, a in self._pages if s <= t_us and (a is None or t_us < a)), None)
            if page is not None:
                start = page + p.tablet_from_us
                if start <= t_us < start + p.tablet_span_us:
                    self._tablet.append(residual)
            elif any(s + p.face_lag_us <= t_us < e for s, e in self._says):
                self._face.append(residual)
        self._pending = kept
        self._pages = [page for page in self._pages if page[0] >= shown_us]
        self._says = [say for say in self._says if say[1] > shown_us]

    def _estimate(self) -> None:
        face, tablet = list(self._face), list(self._tablet)
        if not face and not tablet:
            return
        p = self.params
        residuals = np.array(face + tablet, dtype=np.float64).reshape(-1, 2, 2)
        priors = np.array(
            [PRIORS["face"]] * len(face) + [PRIORS["tablet"]] * len(tablet), dtype=np.float64
        )
        starts = [(0.0, 0.0), self.offset_deg]
        if face:
            starts.append(_median(residuals[: len(face), 0]))
        if tablet:
            starts.append(_median(residuals[len(face) :, 1]))
        best, best_score = starts[0], -math.inf
        for start in starts:
            offset = np.array(start, dtype=np.float64)
            for _ in range(ITERATIONS):
                offset = _em_step(residuals, priors, offset, p.sigma_deg, p.prior_frames)
            score = _score(residuals, priors, offset, p.sigma_deg, p.prior_frames)
            if score > best_score:
                best, best_score = (float(offset[0]), float(offset[1])), score
        limit = p.max_offset_deg
        self.offset_deg = (
            min(limit, max(-limit, best[0])),
            min(limit, max(-limit, best[1])),
        )
        self.updates += 1


def _target_angles(targets: Targets, eye_m: Vec3) -> Residual:
    """The signed (yaw, pitch) degrees of a look at the face and at the tablet from ``eye_m``."""
    angles: list[float] = []
    for point in (targets.face_m, targets.tablet_m):
        yaw, pitch = gaze_angles((point[0] - eye_m[0], point[1] - eye_m[1], point[2] - eye_m[2]))
        angles += [math.degrees(yaw), math.degrees(pitch)]
    return angles[0], angles[1], angles[2], angles[3]


Floats = npt.NDArray[np.float64]


def _median(values: Floats) -> tuple[float, float]:
    middle = np.median(values, axis=0)
    return float(middle[0]), float(middle[1])


def _likelihoods(
    residuals: Floats, priors: Floats, offset: Floats, sigma: float
) -> tuple[Floats, Floats]:
    """Per anchor, the weighted likelihood of the face and tablet explanations (n, 2) and
    the total with the outlier's (n,)."""
    d2 = ((residuals - offset) ** 2).sum(axis=2)
    weighted = priors[:, :2] * np.exp(-d2 / (2.0 * sigma * sigma))
    total = weighted.sum(axis=1) + priors[:, 2] * math.exp(-(OUTLIER_SIGMAS**2) / 2.0)
    return weighted, total


def _em_step(
    residuals: Floats, priors: Floats, offset: Floats, sigma: float, prior_frames: float
) -> Floats:
    weighted, total = _likelihoods(residuals, priors, offset, sigma)
    responsibility = weighted / total[:, None]
    moved = (responsibility[:, :, None] * residuals).sum(axis=(0, 1))
    result: Floats = moved / (prior_frames + responsibility.sum())
    return result


def _score(
    residuals: Floats, priors: Floats, offset: Floats, sigma: float, prior_frames: float
) -> float:
    _, total = _likelihoods(residuals, priors, offset, sigma)
    penalty = prior_frames * float((offset**2).sum()) / (2.0 * sigma * sigma)
    return float(np.log(total).sum()) - penalty
