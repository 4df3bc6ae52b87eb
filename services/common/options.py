"""Command-line options generated from a config dataclass, so no default is typed twice.

``add_config_options(parser, Config)`` adds ``--field-name`` for every field of ``Config``,
typed and defaulted from the dataclass, its help the text in the field's ``Annotated[T,
"help"]``; ``config_from_args(Config, args)`` builds the config back from the parsed options
(its ``__post_init__`` then checks the values, naming the field). Tuples are given
comma-separated; enums and tuples of enums list their valid names in the help and the error.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import types
import typing
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from pcsa_link.algorithms import estimator_models
from pcsa_link.io import load_profile
from pcsa_link.world.profile import RobotProfile
from pcsa_link.world.scenario import Scenario

__all__ = [
    "PROFILE_HELP",
    "add_config_options",
    "add_profile_option",
    "config_from_args",
    "enum_list",
    "int_list",
    "name_list",
    "simulated_profile",
]

PROFILE_HELP = (
    "a robot profile: a name in profiles/, a TOML or JSON file, or inline JSON; its motion "
    "model, noise, start covariance and known-landmark gate replace the scenario's"
)

C = TypeVar("C")


def int_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one integer")
    return values


def name_list(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def enum_list(kind: type[enum.Enum]) -> Callable[[str], tuple[Any, ...]]:
    def parse(text: str) -> tuple[Any, ...]:
        valid = [m.value for m in kind]
        noun = "algorithm" if kind.__name__.endswith("Algorithm") else kind.__name__.lower()
        names = name_list(text)
        unknown = [n for n in names if n not in valid]
        if unknown or not names:
            raise argparse.ArgumentTypeError(
                f"unknown {noun}(s) {', '.join(unknown) or repr(text)}; valid: {', '.join(valid)}"
            )
        return tuple(kind(n) for n in names)

    parse.__name__ = f"{kind.__name__} list"  # argparse names the type in its error
    return parse


def _option(kind: Any, default: Any) -> dict[str, Any]:
    """argparse keywords for a field of type ``kind``."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        return {"type": kind, "choices": list(kind), "default": default}
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        item = args[0]
        shown = ",".join(str(getattr(v, "value", v)) for v in default)
        if isinstance(item, type) and issubclass(item, enum.Enum):
            valid = ", ".join(m.value for m in item)
            suffix = f"; comma-separated, of: {valid} (default: {shown})"
            return {"type": enum_list(item), "default": default, "metavar": "NAMES",
                    "help_suffix": suffix}  # fmt: skip
        parse = int_list if item is int else name_list
        return {"type": parse, "default": default, "metavar": "LIST",
                "help_suffix": f"; comma-separated (default: {shown})"}  # fmt: skip
    if kind is bool:
        return {"action": argparse.BooleanOptionalAction, "default": default}
    if kind in (int, float, str):
        return {"type": kind, "default": default}
    if origin is types.UnionType and len(args) == 2 and type(None) in args:  # X | None
        inner = next(a for a in args if a is not type(None))
        if inner in (int, float, str):
            shown = "none" if default is None else "%(default)s"
            return {"type": inner, "default": default, "help_suffix": f" (default: {shown})"}
    raise TypeError(f"no command-line form for {kind!r}")


def add_config_options(
    parser: argparse.ArgumentParser, config: type[Any], skip: tuple[str, ...] = ()
) -> None:
    defaults = config()
    hints = typing.get_type_hints(config, include_extras=True)
    for field in dataclasses.fields(config):
        if field.name in skip or not field.init:
            continue
        hint = hints[field.name]
        kind, help_text = hint, ""
        if typing.get_origin(hint) is typing.Annotated:
            kind, *extras = typing.get_args(hint)
            help_text = next((e for e in extras if isinstance(e, str)), "")
        keywords = _option(kind, getattr(defaults, field.name))
        suffix = keywords.pop("help_suffix", " (default: %(default)s)")
        parser.add_argument(
            "--" + field.name.replace("_", "-"), help=help_text + suffix, **keywords
        )


def config_from_args(config: type[C], args: argparse.Namespace, **extra: Any) -> C:
    """The config the parsed options describe (fields without an option keep their default)."""
    names = [f.name for f in dataclasses.fields(config) if f.init]  # type: ignore[arg-type]
    values = {n: getattr(args, n) for n in names if hasattr(args, n)}
    return config(**values, **extra)


def add_profile_option(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """``--robot-profile`` (read with ``pcsa_link.io.load_profile``)."""
    shown = "none: the scenario's models" if default is None else "%(default)s"
    parser.add_argument(
        "--robot-profile",
        dest="robot_profile",
        metavar="PROFILE",
        default=default,
        help=f"{PROFILE_HELP} (default: {shown})",
    )


def simulated_profile(name: str | None, scenarios: Iterable[Scenario]) -> RobotProfile | None:
    """The ``--robot-profile`` named, loaded and checked against every simulated scenario
    before any work starts (a differential-drive robot's stops here, with the reason)."""
    profile = None if name is None else load_profile(name)
    for scenario in scenarios:
        estimator_models(scenario, profile)
    return profile
