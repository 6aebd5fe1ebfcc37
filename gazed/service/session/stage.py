"""What a session and a calibration check act through: the daemon's stage."""

from __future__ import annotations

from dataclasses import dataclass

from gazed.core.clock import FrameClock
from gazed.core.timebase import to_s
from gazed.service.bus.payloads import TopicPayload
from gazed.service.bus.publisher import EventPublisher
from gazed.service.host_clock import HostClock
from gazed.service.web.tablet import PageServer
from robot_adapters.base import RobotAdapter


@dataclass(frozen=True, slots=True)
class Stage:
    """What a session and a calibration check act through, the daemon's one of each: the
    robot, the frame clock and the host clock under it, the events, the tablet's pages."""

    robot: RobotAdapter
    clock: FrameClock
    host: HostClock
    publisher: EventPublisher
    pages: PageServer

    def frame_now_us(self) -> int:
        """Now, on the frame clock."""
        return self.clock.to_frame_time(self.host.now_us())

    def publish(self, payload: TopicPayload, t_us: int | None) -> None:
        """Publish an event at ``t_us`` on the frame clock; None: now, as far as the clock
        knows it (no time before the first frame)."""
        if t_us is None:
            t_us = self.clock.frame_time_or_none(self.host.now_us())
        self.publisher.publish(payload, None if t_us is None else to_s(t_us))
