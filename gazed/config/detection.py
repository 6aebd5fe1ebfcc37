"""The detector's sections: ``[detector]`` (the paper's Table I and the kind), ``[adaptive]``
(how the adaptive detector learns an offset) and ``[calibration]`` (the calibration check
that can start it), each a frozen dataclass of checked keys like every section."""

from __future__ import annotations

from dataclasses import dataclass

from gazed.config import checks
from gazed.config.checks import key
from gazed.core.adaptive import AdaptiveParams
from gazed.core.detector import DetectorParams
from gazed.core.timebase import to_us


@dataclass(frozen=True, slots=True)
class DetectorConfig:
    """``[detector]``: the state detector (paper's Table I)."""

    kind: str = key(
        "paper",
        checks.choice("paper", "adaptive"),
        "paper: the paper's detector on the model's gaze; adaptive: the same on gaze "
        "corrected by each participant's offset, learnt from speech and page anchors",
    )
    w_e: float = key(1.0, checks.duration, "engagement window W_e, seconds")
    w_d: float = key(1.0, checks.duration, "disengagement window W_d, seconds")
    tau_e: float = key(0.40, checks.number_in(0.0, 1.0), "tablet share over W_e to exceed")
    tau_d: float = key(0.50, checks.number_in(0.0, 1.0), "face share over W_d to exceed")
    min_samples: int = key(2, checks.integer(1), "the fewest samples a window needs for a decision")
    count_missing: bool = key(False, checks.boolean, "frames without gaze count in the denominator")

    def params(self) -> DetectorParams:
        """The detector's parameters in integer microseconds."""
        return DetectorParams(
            to_us(self.w_e),
            to_us(self.w_d),
            self.tau_e,
            self.tau_d,
            self.min_samples,
            self.count_missing,
        )


@dataclass(frozen=True, slots=True)
class AdaptiveConfig:
    """``[adaptive]``: how ``detector.kind = "adaptive"`` learns a participant's offset."""

    face_lag_s: float = key(
        0.3, checks.number_in(0.0, 10.0), "speech frames are face anchors from this after it starts"
    )
    tablet_from_s: float = key(
        0.5, checks.number_in(0.0, 10.0), "page frames are tablet anchors from this after the show"
    )
    tablet_span_s: float = key(
        10.0, checks.duration, "... for this long, seconds, and never after the reading ended"
    )
    sigma_deg: float = key(
        8.0, checks.number_in(0.5, 45.0), "how far one person's gaze at a target scatters"
    )
    bias_sd_deg: float = key(
        8.0,
        checks.number_in(0.5, 45.0),
        "how large offsets are between people (the prior on the offset), degrees",
    )
    pool: int = key(150, checks.integer(1), "anchors of each kind kept, the most recent")
    look_s: float = key(
        4.0,
        checks.duration,
        "a page's tablet anchors, and a speech's face anchors, weigh at most this long of frames",
    )
    max_offset_deg: float = key(
        45.0, checks.number_in(0.0, 90.0), "the largest correction per angle, degrees"
    )
    min_offset_deg: float = key(
        2.0,
        checks.number_in(0.0, 20.0),
        "corrections are this much smaller, and none below it (the AOIs' margins), degrees",
    )

    def params(self) -> AdaptiveParams:
        """The calibrator's parameters in integer microseconds."""
        return AdaptiveParams(
            face_lag_us=to_us(self.face_lag_s),
            tablet_from_us=to_us(self.tablet_from_s),
            tablet_span_us=to_us(self.tablet_span_s),
            sigma_deg=self.sigma_deg,
            bias_sd_deg=self.bias_sd_deg,
            pool=self.pool,
            look_us=to_us(self.look_s),
            max_offset_deg=self.max_offset_deg,
            min_offset_deg=self.min_offset_deg,
        )


@dataclass(frozen=True, slots=True)
class CalibrationConfig:
    """``[calibration]``: the calibration check (``gazed calibrate``, docs/calibration.md)."""

    face_say: str = key(
        "Please look at my eyes for a few seconds.",
        checks.text,
        "what the robot says to ask for a look at its eyes; empty: nothing",
    )
    tablet_say: str = key(
        "Now please look at the dot on my tablet.",
        checks.text,
        "what it says once the dot is on its tablet; empty: nothing",
    )
    done_say: str = key("Thank you.", checks.text, "what it says at the end; empty: nothing")
    settle_s: float = key(
        0.5, checks.number_in(0.0, 10.0), "after each sentence, frames are not taken for this long"
    )
    collect_s: float = key(
        3.0, checks.number_in(0.5, 60.0), "how long frames are taken at each target, seconds"
    )
    at_start: bool = key(
        False,
        checks.boolean,
        "run the check when the daemon starts, before the session it starts itself "
        "(scenario.autostart, --once)",
    )
