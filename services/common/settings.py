"""What every service's settings share: the Zenoh connection and the configuration sources.

Each service has one ``Settings`` class (pydantic-settings), built once in the CLI and passed to
its ``main``. Sources, highest first: command-line options, ``PCSA_<SERVICE>_*`` environment
variables, the service's table (``[robot]``, ``[estimator]``, …) of the TOML file named by
``PCSA_CONFIG``, the defaults. A bad value stops the service at start-up with the field named.
"""

from __future__ import annotations

import copy
import enum
import json
import logging
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

from pydantic import AfterValidator, BaseModel, Field, SecretStr, model_validator
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from pcsa_link.io import builtin_scenarios, load_scenario
from pcsa_link.radio.profile import PRESETS, preset
from services.security.tls import client_tls

__all__ = [
    "ClockSettings",
    "HTTPSettings",
    "LinkPresetName",
    "Protocol",
    "ProtocolSettings",
    "ScenarioName",
    "ServiceSettings",
    "WritableDirectory",
    "ZenohSettings",
    "check_ros2_clocks",
    "open_zenoh",
    "read_secret",
    "zenoh_client_config",
]

_log = logging.getLogger("pcsa_link.settings")


def zenoh_client_config(
    mode: str,
    connect: list[str],
    listen: list[str] | None = None,
    tls: Path | None = None,
    identity: str = "observer",
) -> str:
    """A Zenoh client's config; with ``tls`` (a ``keys init`` directory's ``tls/``) it presents
    ``identity``'s certificate (mutual TLS: ``services.security.tls``)."""
    config: dict[str, Any] = {
        "mode": mode,
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}},
    }
    if listen:
        config["listen"] = {"endpoints": listen}
    if tls is not None:
        config["transport"] = {"link": {"tls": client_tls(tls, identity)}}
    return json.dumps(config)


def open_zenoh(config: Callable[[], Any], field: str, endpoints: list[str], wait: float) -> Any:
    """A Zenoh session from ``config()``, retried once a second for ``wait`` seconds while
    ``endpoints`` do not answer; then a ValueError naming ``field`` and the endpoints."""
    import zenoh

    deadline = time.monotonic() + wait
    warned = False
    while True:
        try:
            return zenoh.open(config())
        except zenoh.ZError as error:
            if time.monotonic() >= deadline:
                raise ValueError(
                    f"{field}: cannot reach {', '.join(endpoints)} after {wait:g} s: {error}"
                ) from None
            if not warned:
                _log.info("waiting for the Zenoh router at %s", ", ".join(endpoints))
                warned = True
            time.sleep(1.0)


def _scenario(name: str) -> str:

    load_scenario(name)  # an unknown name or a bad file: a ValueError naming what is wrong
    return name


def _link_preset(name: str) -> str:

    preset(name)
    return name


def _writable_directory(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as error:
        raise ValueError(f"cannot write in {str(path)!r}: {error.strerror}") from None
    return path


def _scenario_help() -> str:

    return f"a built-in scenario ({', '.join(builtin_scenarios())}) or a scenario JSON file"


def _preset_help() -> str:

    return f"a link preset: {', '.join(PRESETS)}"


# a scenario (or link preset) checked when the settings are built, its valid names in --help
ScenarioName = Annotated[str, AfterValidator(_scenario), Field(description=_scenario_help())]
LinkPresetName = Annotated[str, AfterValidator(_link_preset), Field(description=_preset_help())]
# a directory that exists (made if need be) and can be written, checked at start-up
WritableDirectory = Annotated[Path, AfterValidator(_writable_directory)]


def field_like(settings: type[BaseModel], name: str, **changes: Any) -> Any:
    """A field with the type constraints (bounds, pattern) and default of ``settings``'
    field ``name``, ``changes`` (a description, say) applied: one service's settings take
    their bounds from another's, as ``up``'s from its children's, so they cannot disagree."""
    info = copy.copy(settings.model_fields[name])
    return FieldInfo.merge_field_infos(info, **changes)


class HTTPSettings(BaseModel):
    """An HTTP API's server: where it listens and what uvicorn logs (a mixin of the
    settings of each service with an API; the link's listens on 8001)."""

    host: str = Field("127.0.0.1", description="address the API binds to")
    port: int = Field(8000, ge=1, le=65535, description="port of the API")
    log_level: str = Field("info", description="uvicorn's log level")
    access_log: bool = Field(False, description="log every HTTP request")


class ServiceSettings(BaseSettings):
    """Settings read from options, ``PCSA_<SERVICE>_*`` and the ``PCSA_CONFIG`` file. Floats
    must be finite (``nan`` and ``inf`` are refused with the field named). An environment
    variable set to ``null`` leaves an optional field unset."""

    # "null" in an environment variable is None: how a compose file leaves one unset
    model_config = SettingsConfigDict(
        extra="forbid", allow_inf_nan=False, env_parse_none_str="null"
    )
    section: ClassVar[str] = ""

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        path = os.environ.get("PCSA_CONFIG")
        if path:
            if not Path(path).is_file():
                raise ValueError(f"PCSA_CONFIG names {path!r}, which is not a file")
            sources.append(
                TomlConfigSettingsSource(
                    settings_cls, toml_file=Path(path), toml_table_header=(cls.section,)
                )
            )
        return tuple(sources)


class ZenohSettings(ServiceSettings):
    """A service that connects to the Zenoh hub."""

    zenoh_mode: Literal["client", "peer"] = "client"
    zenoh_connect: list[str] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"], description="Zenoh endpoints"
    )
    zenoh_wait: float = Field(
        60.0, ge=0.0, description="s to keep trying to reach the hub at start-up"
    )
    zenoh_tls: Path | None = Field(
        None, description="certificates (DIR/tls of keys init): mutual TLS to a tls/ hub"
    )

    def tls_identity(self) -> str:
        """The certificate this service presents to the hub (its access-control identity)."""
        return "observer"

    def open_session(self, identity: str | None = None) -> Any:
        """A Zenoh session, retrying once a second while the hub is not up yet (containers
        start in any order); the last error after ``zenoh_wait`` seconds. ``identity``: the
        certificate to present, when not the service's (a simulator hosting many robots)."""

        import zenoh

        return open_zenoh(
            lambda: zenoh.Config.from_json5(self.zenoh_config_json(identity)),
            "zenoh_connect",
            self.zenoh_connect,
            self.zenoh_wait,
        )

    def zenoh_config_json(self, identity: str | None = None) -> str:
        return zenoh_client_config(
            self.zenoh_mode,
            self.zenoh_connect,
            tls=self.zenoh_tls,
            identity=identity or self.tls_identity(),
        )


class SignedSettings(ZenohSettings):
    """A service whose messages are signed (the teleop's commands, the robot's telemetry):
    it needs a key directory (``pcsa-link keys init DIR``) or, explicitly, ``--insecure``."""

    keys: Path | None = Field(
        None, description="key directory (pcsa-link keys init): sign and verify messages"
    )
    insecure: bool = Field(
        False, description="no signatures: anyone who reaches the hub can drive the robot"
    )

    @model_validator(mode="after")
    def _signed_or_insecure(self) -> SignedSettings:
        if self.keys is None and not self.insecure:
            raise ValueError(
                "keys: give a key directory (made by pcsa-link keys init DIR), or --insecure "
                "to run without signatures"
            )
        if self.keys is not None and not self.keys.is_dir():
            raise ValueError(f"keys: {self.keys} is not a directory")
        return self


class ClockSettings(BaseModel):
    """A service that judges the age of messages stamped by another machine's wall clock
    (``pcsa_link.clock``): what it may assume of that clock, and, for tests and drills, its
    own wall clock shifted in Python (``services.common.shell.WallClock``)."""

    clock_offset_bound: float | None = Field(
        None,
        ge=0.0,
        le=86400.0,
        description="the two clocks are known to agree within this many s (both on NTP): "
        "ages are judged from the first message; unset: learnt from the echoes",
    )
    clock_shift: float = Field(
        0.0, ge=-86400.0, le=86400.0, description="testing: run this process's clock S s ahead"
    )
    clock_drift_ppm: float = Field(
        0.0, ge=-10000.0, le=10000.0, description="testing: and this many ppm fast"
    )


class Protocol(enum.StrEnum):
    PCSA = "pcsa"  # our messages on pcsa/… keys, each signed (docs/security.md)
    ROS2 = "ros2"  # ROS 2's messages on rmw_zenoh's keys (docs/ros2.md)


class ProtocolSettings(BaseModel):
    """Which messages a service speaks on the wire, and in ROS 2 mode its ROS domain."""

    protocol: Protocol = Field(
        Protocol.PCSA,
        description="pcsa: our messages, signed; ros2: ROS 2's on rmw_zenoh's keys (cmd_vel, "
        "odom, …), protected by the transport's mutual TLS and access control only",
    )
    ros_domain: int = Field(0, ge=0, le=232, description="ROS 2 mode: the ROS domain id")


def check_ros2_clocks(protocol: Protocol, clock_offset_bound: float | None) -> None:
    """ROS 2 mode needs the clocks' bound: its messages carry their sender's stamp but no echo
    of the receiver's clock, so the offset cannot be learnt (``pcsa_link.clock``)."""
    if protocol is Protocol.ROS2 and clock_offset_bound is None:
        raise ValueError(
            "clock_offset_bound: in ROS 2 mode a message (a Twist, a DiagnosticArray) carries "
            "its sender's stamp but no echo of this clock to learn the offset from; give the "
            "bound the two clocks are known to agree within (on NTP or chrony: 0.1 s)"
        )


class TokenSettings(BaseModel):
    """An HTTP API's bearer token. A secret is never a command-line option (other users can
    read a process's arguments): ``PCSA_<SERVICE>_TOKEN``, the config file, or ``--token-file``."""

    token: SecretStr | None = Field(None, json_schema_extra={"cli": False})
    token_file: Path | None = Field(
        None, description="read the API token from this file (or set PCSA_<SERVICE>_TOKEN)"
    )

    @model_validator(mode="after")
    def _read_token_file(self) -> TokenSettings:
        if self.token_file is not None:
            self.token = read_secret("token_file", self.token_file)
        return self


def read_secret(field: str, path: Path) -> SecretStr:
    """A token kept in a file (its first line), or a ValueError naming ``field``."""
    try:
        text = path.read_text().strip()
    except OSError as error:
        raise ValueError(f"{field} {path}: {error.strerror}") from None
    if not text:
        raise ValueError(f"{field} {path} is empty")
    return SecretStr(text)
