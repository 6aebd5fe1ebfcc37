"""Loading a configuration: a TOML file and ``--set`` overrides, checked key by key, then
as a whole, and frozen.

Errors are one line per bad key, every one of a file at once, each naming the source, the
key, the bad value and what is allowed.
"""

from __future__ import annotations

import contextlib
import difflib
import json
import os
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from gazed.config.checks import Invalid, check_of
from gazed.config.sections import SECTIONS, Config, section_keys
from gazed.config.toml import MAX_TOML_BYTES, TomlLimit, parse_toml
from gazed.errors import ConfigError
from robot_adapters.secret_file import loose_mode


def _suggest(word: str, options: Sequence[str]) -> str:
    close = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


def _all_keys() -> list[str]:
    return [f"{section}.{key}" for section in SECTIONS for key in section_keys(section)]


def _show(value: Any) -> str:
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def _check_value(source: str, section: str, key: str, value: Any) -> Any:
    if section not in SECTIONS:
        raise ConfigError(
            f"{source}: [{section}]: unknown section{_suggest(section, list(SECTIONS))}; "
            f"allowed: {', '.join(SECTIONS)}"
        )
    keys = section_keys(section)
    if key not in keys:
        # A key put in the wrong section is found there too.
        elsewhere = [f"{s}.{key}" for s in SECTIONS if key in section_keys(s)]
        hint = (
            f" (did you mean {elsewhere[0]}?)"
            if elsewhere
            else _suggest(f"{section}.{key}", [f"{section}.{k}" for k in keys])
        )
        raise ConfigError(
            f"{source}: {section}.{key}: unknown key{hint}; [{section}] allows {', '.join(keys)}"
        )
    try:
        return check_of(keys[key])(value)
    except Invalid as why:
        raise ConfigError(f"{source}: {section}.{key} = {_show(value)}: {why}") from None


MAX_SET_CHARS = 8192
"""The longest ``--set`` value read (a path may be 4096 bytes long)."""


def parse_override(text: str) -> tuple[str, str, Any]:
    """Split ``section.key=value`` into its parts, the value read as a TOML literal."""
    name, sep, raw = text.partition("=")
    section, dot, key = name.strip().partition(".")
    if not sep or not dot or not section or not key:
        raise ConfigError(f"--set {text}: expected section.key=value, e.g. detector.tau_e=0.4")
    raw = raw.strip()
    if len(raw) > MAX_SET_CHARS:
        raise ConfigError(
            f"--set {name.strip()}=: the value is {len(raw)} characters long; at most "
            f"{MAX_SET_CHARS} are read"
        )
    try:
        value = parse_toml(f"v = {raw}")["v"]
    except TomlLimit as why:
        raise ConfigError(f"--set {name.strip()}=: the value is {why}") from None
    except tomllib.TOMLDecodeError:
        # A bare word, path or address such as `face`, `models/m.onnx` or
        # `tcp://127.0.0.1:5570` is meant as a string;
        # anything else is a typo.
        if not raw or not all(c.isalnum() or c in "_-./:" for c in raw):
            raise ConfigError(f"--set {text}: {raw!r} is not a TOML value") from None
        value = raw
    return section, key.strip(), value


def load_config(path: Path | None = None, overrides: Sequence[str] = ()) -> Config:
    """Load ``path`` (or the defaults), apply ``--set`` overrides, validate, freeze."""
    values: dict[str, dict[str, Any]] = {}
    sources: dict[str, str] = {}  # "section.key" -> where its value came from
    errors: list[str] = []
    if path is not None:
        source = str(path)
        try:
            # One byte past the limit is enough to know it is too large.
            with path.open("rb") as stream:
                data = parse_toml(stream.read(MAX_TOML_BYTES + 1).decode("utf-8"))
        except OSError as why:
            raise ConfigError(f"{source}: cannot read the config: {why.strerror}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{source}: not a UTF-8 text file") from None
        except TomlLimit as why:
            raise ConfigError(f"{source}: {why}") from None
        except tomllib.TOMLDecodeError as why:
            raise ConfigError(f"{source}: not valid TOML: {why}") from None
        for section, table in data.items():
            if not isinstance(table, dict):
                errors.append(_not_a_table(source, section, table))
                continue
            if section not in SECTIONS:  # once, not for each of its keys
                with _kept(errors):
                    _check_value(source, section, "", None)
                continue
            for key, value in table.items():
                with _kept(errors):
                    values.setdefault(section, {})[key] = _check_value(source, section, key, value)
                    sources[f"{section}.{key}"] = source
    for text in overrides:
        with _kept(errors):
            section, key, value = parse_override(text)
            values.setdefault(section, {})[key] = _check_value("--set", section, key, value)
            sources[f"{section}.{key}"] = "--set"
    if errors:  # every bad key, one line each: a file is fixed in one go
        raise ConfigError("\n".join(errors))
    # Paths become absolute: "~" is the home of the user gazed runs as, a file's own
    # relative paths are relative to its folder (wherever the service starts), defaults'
    # and --set's to the working directory.
    for section, key in _PATH_KEYS:
        given = values.get(section, {}).get(key, section_keys(section)[key].default)
        if not given:  # an optional path left empty
            continue
        from_file = path is not None and sources.get(f"{section}.{key}") == str(path)
        base = path.parent if from_file and path is not None else Path.cwd()
        values.setdefault(section, {})[key] = str((base / Path(given).expanduser()).absolute())
    config = Config(**{name: cls(**values.get(name, {})) for name, cls in SECTIONS.items()})
    _check_whole(config, sources)
    return config


@contextlib.contextmanager
def _kept(errors: list[str]) -> Iterator[None]:
    """Keeps a key's ConfigError in ``errors`` and goes on to the next key."""
    try:
        yield
    except ConfigError as why:
        errors.append(str(why))


def _not_a_table(source: str, section: str, value: Any) -> str:
    """The line for a top-level ``name = value`` where a ``[section]`` belongs."""
    if section in SECTIONS:
        return f"{source}: {section} = {_show(value)}: [{section}] must be a table"
    owner = [k for k in _all_keys() if k.endswith(f".{section}")]
    hint = f" (did you mean {owner[0]}?)" if owner else ""
    return f"{source}: {section} = {_show(value)}: keys belong in a [section]{hint}"


_PATH_KEYS = (
    ("model", "path"),
    ("face", "model_path"),
    ("robot", "video"),
    ("scenario", "path"),
    ("recording", "dir"),
    ("events", "curve_server_secret"),
    ("events", "curve_allowed_clients"),
    ("console", "token_file"),
    ("lsl", "config_file"),
)


def _check_whole(config: Config, sources: Mapping[str, str]) -> None:
    _check_curve(config, sources)
    geometry = config.geometry
    if geometry.eye == "face" and config.face.detector == "none":
        source = sources.get("geometry.eye", sources.get("face.detector", "defaults"))
        raise ConfigError(
            f'{source}: geometry.eye = "face": needs face landmarks, which face.detector = '
            '"none" does not give; use face.detector = "yunet" or geometry.eye = "fixed"'
        )
    pose = geometry.pose()
    normal = tuple(pose.rotation[i][2] for i in range(3))
    eye, origin = geometry.eye_position_m, pose.origin_m
    distance = sum(normal[i] * (eye[i] - origin[i]) for i in range(3))
    if abs(distance) < 1e-6:
        names = ("eye_position_m", "plane_origin_m", "plane_rotation")
        source = next(
            (sources[f"geometry.{n}"] for n in names if f"geometry.{n}" in sources), "defaults"
        )
        raise ConfigError(
            f"{source}: geometry.eye_position_m = {_show(list(eye))}: lies on the robot plane "
            "(geometry.plane_origin_m, plane_rotation); the eyes must be in front of it"
        )


def _check_curve(config: Config, sources: Mapping[str, str]) -> None:
    """``events.curve_*``: both or neither; the secret a readable file, the clients a
    readable folder holding at least one public ``.key`` file (else nobody gets in)."""
    secret, allowed = config.events.curve_server_secret, config.events.curve_allowed_clients
    if not secret and not allowed:
        return
    if not secret or not allowed:
        given = "events.curve_server_secret" if secret else "events.curve_allowed_clients"
        raise ConfigError(
            f"{sources.get(given, 'defaults')}: {given} is set but not its partner: CURVE "
            "needs both events.curve_server_secret (the server's .key_secret file) and "
            "events.curve_allowed_clients (the folder of allowed clients' .key files); "
            "gazed keys new DIR makes them"
        )
    where = sources.get("events.curve_server_secret", "defaults")
    try:
        with Path(secret).open("rb") as stream:
            stream.read(1)
            mode = os.fstat(stream.fileno()).st_mode
    except OSError as why:
        raise ConfigError(
            f"{where}: events.curve_server_secret = {_show(secret)}: cannot read it "
            f"({why.strerror}); give the server.key_secret file of gazed keys new"
        ) from None
    loose = loose_mode("events.curve_server_secret", secret, mode)
    if loose is not None:
        raise ConfigError(f"{where}: {loose}")
    where = sources.get("events.curve_allowed_clients", "defaults")
    folder = Path(allowed)
    try:
        keys = [p for p in folder.iterdir() if p.suffix == ".key"]
    except OSError as why:
        raise ConfigError(
            f"{where}: events.curve_allowed_clients = {_show(allowed)}: cannot read the "
            f"folder ({why.strerror}); give the clients folder of gazed keys new"
        ) from None
    if not keys:
        raise ConfigError(
            f"{where}: events.curve_allowed_clients = {_show(allowed)}: holds no public .key "
            "file, so no client could connect; put each allowed client's .key file there"
        )
