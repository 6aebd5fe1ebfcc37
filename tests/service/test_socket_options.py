"""Socket options ZeroMQ cannot take (gazed/service/bus/sockets.py): a high-water mark
beyond int32 is one config error at load, and a socket whose option fails is closed, so
that its context still terminates."""

from __future__ import annotations

import threading
from typing import Any

import pytest
import zmq

from gazed.config import load_config
from gazed.errors import ConfigError
from gazed.service.bus.publisher import EventPublisher
from gazed.service.bus.sockets import set_option


def test_an_hwm_beyond_int32_is_one_config_error() -> None:
    with pytest.raises(ConfigError, match=r"events\.hwm = 1099511627776: must be an integer"):
        load_config(overrides=["events.hwm=1099511627776"])
    assert load_config(overrides=[f"events.hwm={2**31 - 1}"]).events.hwm == 2**31 - 1


def test_a_socket_whose_option_fails_is_closed_and_the_context_terminates() -> None:
    with pytest.raises(ConfigError, match=r"events\.hwm = 1099511627776"):
        EventPublisher("tcp://127.0.0.1:0", hwm=2**40)
    context: zmq.Context[Any] = zmq.Context()
    socket = context.socket(zmq.PUB)
    with pytest.raises(ConfigError, match=r"events\.hwm = -1"):
        set_option(socket, zmq.SNDHWM, -1, "events.hwm")
    assert socket.closed
    done = threading.Thread(target=context.term, daemon=True)
    done.start()
    done.join(30)
    assert not done.is_alive(), "context.term() hung on a socket left open"
