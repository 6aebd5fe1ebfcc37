"""Out of descriptors, a listener's failed accepts are counted and logged in proportion
(gazed/service/loop_errors.py): asyncio alone logs a traceback per failed ``accept()``, up
to the listen backlog per wake-up."""

from __future__ import annotations

import json

from tests.support.scripts import run_result

_STORM = """
import asyncio, io, json, os, resource, socket, sys
from gazed.logs import configure_logging
from gazed.service.loop_errors import LoopErrors
logged = io.StringIO()
configure_logging(json_output=True, stream=logged)
errors = LoopErrors()

async def main():
    errors.install()
    server = await asyncio.get_running_loop().create_server(asyncio.Protocol, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (256, hard))
    # Connections waiting in the backlog, then every descriptor taken: each accept fails.
    clients = [socket.create_connection(("127.0.0.1", port)) for _ in range(20)]
    held = []
    try:
        while True:
            held.append(os.open(os.devnull, os.O_RDONLY))
    except OSError:
        pass
    await asyncio.sleep(2.5)
    for fd in held:
        os.close(fd)
    errors.remove()
    server.close()

asyncio.run(main())
print("RESULT", json.dumps({"failures": errors.accept_failures, "log": logged.getvalue()}))
"""


def test_failed_accepts_out_of_descriptors_are_counted_and_logged_in_proportion() -> None:
    result = run_result(_STORM, timeout_s=60)
    lines = [json.loads(line) for line in result["log"].splitlines()]
    failures = result["failures"]
    assert failures >= 20  # each wake-up tries every waiting connection, again each second
    assert all(line["event"].startswith("a connection could not be accepted") for line in lines)
    assert all("exception" not in line for line in lines)  # no traceback
    assert lines[-1]["accept_failures"] <= failures
    assert len(lines) <= failures.bit_length()  # the 1st, 2nd, 4th, 8th...
