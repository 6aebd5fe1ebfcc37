"""The adaptive detector's per-participant gaze offset (algorithm.md, 11).

A gaze model's error is mostly a constant per person, and the robot gives anchors for free:
people mostly look at its face while it speaks, and read the tablet after a page appears.
:class:`OffsetCalibrator` estimates the offset at every page show (page 1 early, from the
greeting or its first reading); pure, it decides by capture times, so a replay redoes it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from gazed.core.geometry import Vec3, gaze_angles

# The mixture's weights (face, tablet, neither) that each kind of anchor starts from: a
# speech anchor is mostly a look at the face, a page anchor mostly reading. Each pool's
# weights are then estimated from its anchors (with these as a weak prior of
# WEIGHT_PSEUDO anchors), so a participant who reads on while the robot speaks, or looks
# back early, does not pull the offset towards the wrong target.
# The two are mirror images: when the anchors show a single cluster, explaining it as the
# face or as the tablet fits equally well, and the prior on the offset picks the smaller.
PRIORS = {"face": (0.6, 0.3, 0.1), "tablet": (0.3, 0.6, 0.1)}
WEIGHT_PSEUDO = 5.0
OUTLIER_SIGMAS = 3.0
"""An anchor further than this many sigmas from both targets is explained by neither."""
FAR = math.exp(-(OUTLIER_SIGMAS**2) / 2.0)
ITERATIONS = 10
"""EM steps from each start."""
MIN_TABLET = 5
"""No estimate before this many tablet anchors: speech alone (before the first page) cannot
tell a look at the face from reading seen through an offset, and guessing costs page 1."""
EARLY_US = 2_500_000
"""A page shown without tablet anchors (page 1, without a calibration check) is estimated
once more this long after its tablet window opens, from its first reading (and the speech
before it, when decisive): soon enough for the paper's windows to use it when the reader
looks back."""
AGREE_DEG = 12.0
"""An estimate is made only when the face and the tablet anchors see the same offset: their
medians (the face anchors' as looks at the face, or at the tablet for a listener who reads
on, the tablet anchors' as looks at the tablet) within this many degrees of each other. A
look at someone held through a page, with few pages so far, gives two pictures, not one."""
EARLY_SE = 1.0
"""Its correction is smaller by this many standard errors more (``sigma / sqrt(weight of
the anchors)``): few anchors, and a zero-bias participant's noise must not cost page 1."""
ONE_CLUSTER = 0.7
"""When the greeting is not decisive, the first reading alone gives the early estimate, but
only when it is one cluster: at least this share of its frames within two sigmas of the
offset it gives. A reader who glances about the room meanwhile gives two, and no estimate."""
ALONE_LIMIT_DEG = 25.0
"""The largest offset per angle an estimate from the tablet anchors alone gives. Speech that
agrees with the reading makes a large offset believable; without it a long look elsewhere
that outnumbers short readings would pass for the tablet seen through one. (A limit of 25
for every estimate left people with glasses under the simulated x2.5 bias part-corrected.)"""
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
    tablet_span_us: int = 10_000_000
    """...for this long, and never after the page's reading ended (its completion or
    advance): by default the whole reading, whose centre is the text's (its first seconds
    are the top lines)."""
    sigma_deg: float = 8.0
    """How far one person's gaze at a target scatters around it, degrees."""
    bias_sd_deg: float = 8.0
    """How large offsets are between people (the prior on the offset), degrees: few anchors
    move the offset little, and of two explanations the data fits equally the smaller
    offset wins."""
    pool: int = 150
    """Anchors kept of each kind, the most recent."""
    look_us: int = 4_000_000
    """The most one look weighs: a page's tablet anchors, and a speech's face anchors,
    weigh together at most as much as this long of frames (each frame ``look / window``
    when its window is longer), since the frames of one steady look are not independent."""
    max_offset_deg: float = 45.0
    """The largest offset, per angle, degrees: each estimate is clipped to it, and one made
    from the tablet anchors alone (no speech that agrees) to :data:`ALONE_LIMIT_DEG`."""
    min_offset_deg: float = 2.0
    """Each angle's correction is the estimate moved this much towards zero (none when it is
    smaller): below it the AOIs' margins absorb the bias, and a zero-bias participant's
    estimation noise would only cost them turns."""

    def __post_init__(self) -> None:
        if min(self.face_lag_us, self.tablet_from_us) < 0 or self.tablet_span_us <= 0:
            raise ValueError("adaptive lags must be >= 0 and the tablet span > 0")
        if self.look_us <= 0:
            raise ValueError("adaptive look must be > 0")
        if not (self.sigma_deg > 0 and self.bias_sd_deg > 0 and self.max_offset_deg >= 0):
            raise ValueError("adaptive sigma_deg and bias_sd_deg must be > 0, max_offset >= 0")
        if self.min_offset_deg < 0:
            raise ValueError("adaptive min_offset_deg must be >= 0")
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
Anchor = tuple[Residual, float]
"""An anchor's residual and its weight (one for a frame of a look no longer than a look)."""


class OffsetCalibrator:
    """Estimates one participant's gaze offset from the session's anchors.

    Call :meth:`say` for every speech interval (at the latest before the page after it is
    shown), :meth:`shown` and :meth:`finished` as pages come and go (the page sequence
    does), and per frame with gaze :meth:`before` and then :meth:`observe`, in processing
    order. :attr:`offset_deg` is the correction to subtract from the signed gaze.
    """

    __slots__ = (
        "_due_us",
        "_early_us",
        "_face",
        "_fixed",
        "_pages",
        "_pending",
        "_says",
        "_tablet",
        "_targets",
        "estimate_deg",
        "offset_deg",
        "params",
        "updates",
    )

    def __init__(self, params: AdaptiveParams, targets: Targets, eye_m: Vec3 | None) -> None:
        self.params = params
        self._targets = targets
        # With a fixed eye position the targets' directions never change.
        self._fixed = None if eye_m is None else target_angles(targets, eye_m)
        self._face: deque[Anchor] = deque(maxlen=params.pool)
        self._tablet: deque[Anchor] = deque(maxlen=params.pool)
        self._pending: deque[tuple[int, Residual]] = deque(maxlen=PENDING)
        self._says: list[tuple[int, int]] = []
        self._pages: list[tuple[int, int | None]] = []
        """The pages shown since the last estimate: (shown, reading ended or None)."""
        self._due_us: int | None = None
        self._early_us: int | None = None
        """When the page on screen, shown without tablet anchors to estimate from, is
        estimated again from its own first reading (and the speech before it)."""
        self.estimate_deg = (0.0, 0.0)
        """The latest estimate of the participant's offset, (yaw, pitch) degrees."""
        self.offset_deg = (0.0, 0.0)
        """The correction in force, (yaw, pitch) degrees in the signed gaze's frame: the
        estimate less ``min_offset_deg`` towards zero."""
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
        self._early_us = None

    def finished(self, t_us: int) -> None:
        """The newest page's reading ended at ``t_us`` (its gaze completion, in button mode
        the shadow detector's, or its advance): later frames of it are no anchors."""
        if self._pages and self._pages[-1][1] is None:
            self._pages[-1] = (self._pages[-1][0], t_us)

    def anchor(self, kind: AnchorKind, yaw_deg: float, pitch_deg: float, eye_m: Vec3) -> None:
        """An explicit anchor (the calibration check): signed gaze while looking at a target."""
        pool = self._face if kind is AnchorKind.FACE else self._tablet
        pool.append((self._residual(yaw_deg, pitch_deg, eye_m), 1.0))

    # --- per frame ------------------------------------------------------------------------

    def before(self, t_us: int) -> None:
        """Re-estimate, if a page was shown at or before ``t_us`` since the last estimate, or
        if the early estimate of a page shown without tablet anchors is due (11.4)."""
        due = self._due_us
        if due is not None and t_us >= due:
            self._due_us = None
            self._classify(due)
            self._estimate()
            if len(self._tablet) < MIN_TABLET:
                self._early_us = due + self.params.tablet_from_us + EARLY_US
        early = self._early_us
        if early is not None and t_us >= early:
            self._early_us = None
            self._estimate(self._reading_so_far(early))

    def observe(self, t_us: int, yaw_deg: float, pitch_deg: float, eye_m: Vec3) -> None:
        """A frame with gaze (signed, uncorrected degrees) captured at ``t_us``. What kind of
        anchor it is, if any, is decided by its time alone at the next estimate, when the
        page it fell in has ended and the speech around it is known."""
        self._pending.append((t_us, self._residual(yaw_deg, pitch_deg, eye_m)))

    # --- the estimate ---------------------------------------------------------------------

    def _residual(self, yaw_deg: float, pitch_deg: float, eye_m: Vec3) -> Residual:
        fy, fp, ty, tp = self._fixed or target_angles(self._targets, eye_m)
        return (yaw_deg - fy, pitch_deg - fp, yaw_deg - ty, pitch_deg - tp)

    def _classify(self, shown_us: int) -> None:
        """Sort the frames captured before the show at ``shown_us`` into the pools, by time:
        a frame of a page's reading (shown <= t < ended) is a tablet anchor inside the page's
        tablet window; any other frame is a face anchor while the robot speaks. Each page's
        and each speech's anchors weigh together at most one look."""
        p = self.params
        kept: deque[tuple[int, Residual]] = deque(maxlen=PENDING)
        tablet: dict[tuple[int, int | None], list[Residual]] = {}
        face: dict[tuple[int, int], list[Residual]] = {}
        for t_us, residual in self._pending:
            if t_us >= shown_us:
                kept.append((t_us, residual))
                continue
            page = next(
                ((s, a) for s, a in self._pages if s <= t_us and (a is None or t_us < a)), None
            )
            if page is not None:
                start = page[0] + p.tablet_from_us
                if start <= t_us < start + p.tablet_span_us:
                    tablet.setdefault(page, []).append(residual)
                continue
            say = next((say for say in self._says if say[0] + p.face_lag_us <= t_us < say[1]), None)
            if say is not None:
                face.setdefault(say, []).append(residual)
        for (shown, ended), residuals in tablet.items():
            end = shown + p.tablet_from_us + p.tablet_span_us
            window = min(end, shown_us if ended is None else ended) - shown - p.tablet_from_us
            weight = min(1.0, p.look_us / window)
            self._tablet.extend((residual, weight) for residual in residuals)
        for (start, end), residuals in face.items():
            weight = min(1.0, p.look_us / (end - start - p.face_lag_us))
            self._face.extend((residual, weight) for residual in residuals)
        self._pending = kept
        self._pages = [page for page in self._pages if page[0] >= shown_us]
        self._says = [say for say in self._says if say[1] > shown_us]

    def _reading_so_far(self, until_us: int) -> list[Anchor]:
        """The tablet anchors of the page on screen captured before ``until_us``, for one
        estimate only: they are sorted for good at the next show."""
        p = self.params
        shown, ended = self._pages[-1]
        start = shown + p.tablet_from_us
        end = min(until_us, start + p.tablet_span_us, until_us if ended is None else ended)
        if end <= start:
            return []
        weight = min(1.0, p.look_us / (end - start))
        return [(r, weight) for t, r in self._pending if start <= t < end]

    def _estimate(self, reading: list[Anchor] | None = None) -> None:
        """Fit the offset to the pools (and ``reading``, the page's first reading, for the
        early estimate, which is kept only when decisive) and set the correction."""
        face, tablet = list(self._face), list(self._tablet) + (reading or [])
        if len(tablet) < MIN_TABLET:
            return
        p = self.params
        tablet_pool = _pool(tablet, "tablet")
        # Componentwise medians of each pool's residuals to both targets, at once.
        tablet_median = np.median(tablet_pool[0], axis=0)
        reading_median = (float(tablet_median[2]), float(tablet_median[3]))
        starts = [(0.0, 0.0), self.estimate_deg]
        pools = [tablet_pool]
        if face:
            face_pool = _pool(face, "face")
            face_median = np.median(face_pool[0], axis=0)
            if _agree(face_median, reading_median, early=reading is not None):
                pools.insert(0, face_pool)
                starts.append((float(face_median[0]), float(face_median[1])))
            elif reading is None:
                return
            # Early, a greeting that says nothing clear is left out: the reading alone.
        starts.append(reading_median)
        dead = p.min_offset_deg
        if reading is not None:
            weight = sum(float(weights.sum()) for _, weights, _ in pools)
            dead += EARLY_SE * p.sigma_deg / math.sqrt(weight)
        limit = p.max_offset_deg if len(pools) == 2 else min(p.max_offset_deg, ALONE_LIMIT_DEG)
        mixture = _Mixture(pools, p.sigma_deg, p.bias_sd_deg, limit)
        offsets, scores = mixture.fit(np.array(starts, dtype=np.float64))
        estimate = offsets[int(np.argmax(scores))]  # the first of equal scores
        if reading is not None and len(pools) == 1 and not _one_cluster(reading, estimate, p):
            return
        self.estimate_deg = (float(estimate[0]), float(estimate[1]))
        # Each angle moved min_offset_deg towards zero: a zero-bias participant's estimation
        # noise is not corrected, and a real offset keeps all but what the margins absorb.
        kept = np.sign(estimate) * np.maximum(0.0, np.abs(estimate) - dead)
        self.offset_deg = (float(kept[0]), float(kept[1]))
        self.updates += 1


def _agree(speech: Floats, reading: tuple[float, float], *, early: bool) -> bool:
    """Whether the face anchors, of median residuals ``speech`` (to the face, then to the
    tablet), and the tablet anchors, of median residual ``reading`` to the tablet, see one
    offset: the speech's median as looks at the face within :data:`AGREE_DEG` of the
    reading's; or, but for the early estimate, as looks at the tablet (a listener who reads
    on while the robot speaks). Early, the face must also fit better than the tablet, or a
    greeting spent reading could pass."""
    as_face = math.dist((speech[0], speech[1]), reading)
    as_tablet = math.dist((speech[2], speech[3]), reading)
    if early:
        return as_face <= AGREE_DEG and as_face <= as_tablet
    return min(as_face, as_tablet) <= AGREE_DEG


def _pool(anchors: list[Anchor], kind: str) -> tuple[Floats, Floats, Floats]:
    """A pool as the mixture takes it: residuals, weights and nominal weights."""
    return (
        np.array([r for r, _ in anchors], dtype=np.float64),
        np.array([w for _, w in anchors], dtype=np.float64),
        np.array(PRIORS[kind], dtype=np.float64),
    )


def _one_cluster(reading: list[Anchor], offset: Floats, params: AdaptiveParams) -> bool:
    """Whether at least :data:`ONE_CLUSTER` of the reading's frames (by weight) look at the
    tablet within two sigmas of ``offset`` (none when there are no frames)."""
    if not reading:
        return False
    residuals = np.array([r for r, _ in reading], dtype=np.float64)
    weights = np.array([w for _, w in reading], dtype=np.float64)
    near = np.hypot(residuals[:, 2] - offset[0], residuals[:, 3] - offset[1])
    inside = weights[near < 2.0 * params.sigma_deg].sum()
    return bool(inside >= ONE_CLUSTER * weights.sum())


def target_angles(targets: Targets, eye_m: Vec3) -> tuple[float, float, float, float]:
    """The signed (yaw, pitch) degrees of a look at the face and then at the tablet from
    ``eye_m``."""
    angles: list[float] = []
    for point in (targets.face_m, targets.tablet_m):
        yaw, pitch = gaze_angles((point[0] - eye_m[0], point[1] - eye_m[1], point[2] - eye_m[2]))
        angles += [math.degrees(yaw), math.degrees(pitch)]
    return angles[0], angles[1], angles[2], angles[3]


Floats = npt.NDArray[np.float64]


class _Mixture:
    """Anchors explained by the face, the tablet or neither, around one offset: per pool
    its own weights, a Gaussian of sigma around each target shifted by the offset, a flat
    outlier level, and a Gaussian prior of bias_sd on the offset, held within +-limit
    (algorithm.md, 11.3). Every start is fitted at once (one row each)."""

    def __init__(
        self, pools: list[tuple[Floats, Floats, Floats]], sigma: float, bias_sd: float, limit: float
    ) -> None:
        self._pools = pools
        """Per pool: its anchors' residuals (n, 4: face yaw, pitch, tablet yaw, pitch), the
        anchors' weights (n) and its nominal weights (face, tablet, neither)."""
        self._scale = 1.0 / (2.0 * sigma * sigma)
        self._shrink = (sigma / bias_sd) ** 2
        self._bias_sd = bias_sd
        self._limit = limit

    def fit(self, starts: Floats) -> tuple[Floats, Floats]:
        """EM from each start (rows): the offsets reached and their scores (the log
        posterior)."""
        offset = np.clip(starts, -self._limit, self._limit)
        weights = [np.tile(nominal, (len(starts), 1)) for _, _, nominal in self._pools]
        for _ in range(ITERATIONS):
            moved = np.zeros_like(offset)
            mass = np.zeros(len(offset))
            for i, (residuals, counts_as, nominal) in enumerate(self._pools):
                face, tablet, neither, _ = self._explain(residuals, offset, weights[i])
                face, tablet, neither = face * counts_as, tablet * counts_as, neither * counts_as
                explained = np.stack([face.sum(1), tablet.sum(1), neither.sum(1)], axis=1)
                counts = explained + WEIGHT_PSEUDO * nominal
                weights[i] = counts / counts.sum(axis=1, keepdims=True)
                moved[:, 0] += face @ residuals[:, 0] + tablet @ residuals[:, 2]
                moved[:, 1] += face @ residuals[:, 1] + tablet @ residuals[:, 3]
                mass += explained[:, 0] + explained[:, 1]
            # Held within the largest correction at every step, not only at the end: no
            # start wanders beyond it on the way.
            offset = np.clip(moved / (mass + self._shrink)[:, None], -self._limit, self._limit)
        return offset, self._score(offset, weights)

    def _score(self, offset: Floats, weights: list[Floats]) -> Floats:
        """The log posterior of each row's offset with its pools' weights."""
        score: Floats = -(offset**2).sum(axis=1) / (2.0 * self._bias_sd**2)
        for i, (residuals, counts_as, nominal) in enumerate(self._pools):
            total = self._explain(residuals, offset, weights[i])[3]
            score += np.log(total) @ counts_as
            score += WEIGHT_PSEUDO * (nominal * np.log(weights[i])).sum(axis=1)
        return score

    def _explain(
        self, residuals: Floats, offset: Floats, weights: Floats
    ) -> tuple[Floats, Floats, Floats, Floats]:
        """Per start and anchor (rows, columns): the responsibilities of the face, the
        tablet and neither, and the total weighted likelihood."""
        by, bp = offset[:, 0:1], offset[:, 1:2]
        d_face = (residuals[:, 0] - by) ** 2 + (residuals[:, 1] - bp) ** 2
        d_tablet = (residuals[:, 2] - by) ** 2 + (residuals[:, 3] - bp) ** 2
        face = weights[:, 0:1] * np.exp(-self._scale * d_face)
        tablet = weights[:, 1:2] * np.exp(-self._scale * d_tablet)
        neither = weights[:, 2:3] * FAR
        total = face + tablet + neither
        return face / total, tablet / total, neither / total, total
