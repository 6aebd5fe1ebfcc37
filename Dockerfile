# gazed against its mock robot: `docker run` shows the whole loop without a robot or weights.
#
#   docker build --platform linux/amd64 -t gazed .
#   docker run --rm -it -p 127.0.0.1:8080:8080 -p 127.0.0.1:8081:8081 -p 127.0.0.1:5570:5570 -p 127.0.0.1:5571:5571 gazed
#
# 127.0.0.1 publishes the ports on this machine only: a bare -p 8080:8080 publishes them on
# every address of the host, to the whole network. Inside the container they are bound on
# every address, so that -p reaches them:
#   8080  the tablet pages over HTTP (the demo prints the /<key>/tablet URL that follows the session)
#   8081  the experimenter's console (the demo makes it a token and prints /console?token=...)
#   5570  ZeroMQ PUB, the live events (`gazed events --endpoint tcp://localhost:5570`)
#   5571  ZeroMQ control socket (`gazed control status --endpoint tcp://localhost:5571`)
# linux/amd64 only: qi (the NAOqi bindings) publishes wheels for Linux x86-64 alone.
FROM --platform=linux/amd64 python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    XDG_CACHE_HOME=/tmp/cache

WORKDIR /opt/gazed
COPY pyproject.toml README.md LICENSE ./
COPY gazed ./gazed
COPY robot_adapters ./robot_adapters
COPY configs ./configs
# The same install as the README's first command (CI checks it in a fresh virtual
# environment, since no Docker engine runs there).
RUN python3 -m venv /opt/venv && /opt/venv/bin/pip install '.[pepper]'

ENV PATH=/opt/venv/bin:$PATH
RUN useradd --create-home gazed
USER gazed
WORKDIR /home/gazed
EXPOSE 8080 8081 5570 5571
CMD ["gazed", "demo", \
     "--set", "pages.listen=0.0.0.0:8080", \
     "--set", "pages.public_url=http://localhost:8080", \
     "--set", "pages.allow=[\"0.0.0.0/0\"]", \
     "--set", "console.listen=0.0.0.0:8081", \
     "--set", "events.pub=tcp://0.0.0.0:5570", \
     "--set", "events.control=tcp://0.0.0.0:5571"]
