"""Camera backends behind one registry: a spec string opens a source, with typed options per backend.

Specs: `sim`, `replay:PATH`, `lucid[:SERIAL]`, `genicam[:CTI]`, `prophesee[:SERIAL]`. Each backend is
one module with a factory (and, for live cameras, an options dataclass: its rig.toml table) and one
`register(...)` line below; modules are imported on first use, so a missing SDK costs nothing until
that backend is asked for. A new camera: write its module, add its line.

    source = open_source("lucid:223400123", Role.RS, config=load_rig_config(path), where=str(path))
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from drivers.errors import RigError, first_line
from drivers.vocabulary import Role

__all__ = ["BACKENDS", "BackendError", "BackendKind", "OpenContext", "Role", "backend_options", "known_specs",
           "load_rig_config", "open_source", "option_names", "parse_spec", "register", "sim_tables"]


class BackendError(RigError):
    """An unknown backend spec, a backend used in the wrong role, or a bad rig.toml setting."""


@dataclass
class OpenContext:
    """What a factory may need beyond its spec and options.

    `sim_config` is the simulated rig's configuration (the CLI builds it from rig.toml and its
    options); `shared` holds what the two roles of one run share (the one `SimRig`).
    """

    duration_s: float | None = None
    sim_config: object = None
    shared: dict = field(default_factory=dict)


@dataclass(frozen=True)
class BackendKind:
    """One registered backend.

    Attributes:
        name: the spec's prefix.
        roles: which sides of the rig it can be.
        factory: "module:function", called as function(arg, role, options, context) -> source.
        arg: what may follow the colon ("SERIAL", "CTI", "PATH"; "" for nothing).
        arg_required: whether the colon part must be given.
        options: "module:Dataclass" of its rig.toml table (named like the backend), or "".
        summary: one line for help texts.
    """

    name: str
    roles: tuple[Role, ...]
    factory: str
    summary: str
    arg: str = ""
    arg_required: bool = False
    options: str = ""
    live: bool = True

    @property
    def spec(self) -> str:
        if not self.arg:
            return self.name
        return f"{self.name}:{self.arg}" if self.arg_required else f"{self.name}[:{self.arg}]"


BACKENDS: dict[str, BackendKind] = {}


def register(kind: BackendKind) -> BackendKind:
    BACKENDS[kind.name] = kind
    return kind


register(BackendKind("sim", (Role.RS, Role.EVENTS), "drivers.sim.rig:open_sim_source",
                     "the simulated rig (configured by rig.toml's [scene], [rs], [events], [clock], [sync])",
                     live=False))
register(BackendKind("replay", (Role.RS, Role.EVENTS), "drivers.replay:open_replay_source",
                     "a recorded session file", arg="PATH", arg_required=True, live=False))
register(BackendKind("lucid", (Role.RS,), "drivers.lucid:open_lucid_source", "a LUCID camera through arena_api",
                     arg="SERIAL", options="drivers.lucid:LucidOptions"))
register(BackendKind("genicam", (Role.RS,), "drivers.genicam:open_genicam_source",
                     "any GenICam camera through harvesters and a GenTL producer", arg="CTI",
                     options="drivers.genicam:GenTLOptions"))
register(BackendKind("prophesee", (Role.EVENTS,), "drivers.prophesee:open_prophesee_source",
                     "a Prophesee camera through Metavision HAL (OpenEB)", arg="SERIAL",
                     options="drivers.prophesee:PropheseeOptions"))


def known_specs() -> str:
    return ", ".join(kind.spec for kind in BACKENDS.values())


def parse_spec(spec: str, role: Role | str) -> tuple[BackendKind, str | None]:
    """The registered backend a spec names, and what followed its colon (None when nothing did)."""
    role = Role(role)
    name, colon, arg = str(spec).partition(":")
    kind = BACKENDS.get(name.strip().lower())
    if kind is None:
        raise BackendError(f"unknown backend {spec!r}; known: {known_specs()}")
    if role not in kind.roles:
        other = ", ".join(_ROLE_FLAGS[r] for r in kind.roles)
        raise BackendError(f"{kind.name} is {_role_words(kind.roles[0])} backend: use it with {other}")
    if kind.arg_required and not arg:
        raise BackendError(f"{kind.name} needs a {kind.arg.lower()}: {kind.name}:{kind.arg}")
    if arg and not kind.arg:
        raise BackendError(f"{kind.name} takes nothing after ':' (got {spec!r})")
    return kind, (arg or None) if colon else None


def open_source(spec: str, role: Role | str, *, config: Mapping | None = None, where: str = "rig config",
                context: OpenContext | None = None):
    """A frame source (role rs) or event source (role events; "ev" reads too), not yet opened.

    Args:
        spec: e.g. "sim", "replay:session.mcap", "lucid:223400123".
        config: a rig config (`load_rig_config`); the backend's table gives its options.
        where: names the config in errors (its path).
        context: shared state for the run (the simulated rig, the duration).

    Raises:
        BackendError: unknown spec, wrong role, missing argument, or a bad option (one line).
        DeviceError: the backend's SDK is missing (raised by the backend itself).
    """
    kind, arg = parse_spec(spec, role)
    options = backend_options(kind.name, (config or {}).get(kind.name, {}), where)
    factory = _load(kind.factory)
    return factory(arg, Role(role), options, context or OpenContext())


def option_names(name: str) -> list[str]:
    """The keys of a backend's rig.toml table (none for backends without options)."""
    kind = BACKENDS[name]
    return [f.name for f in dataclasses.fields(_load(kind.options))] if kind.options else []


def backend_options(name: str, table: object, where: str = "rig config"):
    """A backend's rig.toml table as its typed options (None for backends without options).

    Raises:
        BackendError: not a table, an unknown key, or a value of the wrong type or range.
    """
    kind = BACKENDS[name]
    if not kind.options:
        if table:
            raise BackendError(f"{where}: [{name}] has no settings")
        return None
    cls = _load(kind.options)
    if not isinstance(table, Mapping):
        raise BackendError(f"{where}: [{name}] must be a table of settings")
    hints = typing.get_type_hints(cls)
    known = option_names(name)
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise BackendError(f"{where}: [{name}] has unknown key(s) {unknown}; known: {', '.join(known)}")
    values = {}
    for key, value in table.items():
        problem = _type_problem(value, hints[key])
        if problem:
            raise BackendError(f"{where}: [{name}] {key} must be {problem}")
        values[key] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as error:
        raise BackendError(f"{where}: [{name}] {error}") from None


_LIVE_TABLES = ("lucid", "genicam", "prophesee")


def load_rig_config(path: str | Path) -> dict:
    """A rig.toml: the live cameras' tables and the simulated rig's, validated; the parsed dict.

    Raises:
        RigError: unreadable, not TOML, or a setting of the wrong name, type or range (one line,
            starting with the path).
    """
    from drivers.sim import SimConfig

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as error:
        raise BackendError(f"{path}: cannot read: {error.strerror}") from None
    except UnicodeDecodeError:
        raise BackendError(f"{path}: not a text file") from None
    except tomllib.TOMLDecodeError as error:
        raise BackendError(f"{path}: not valid TOML: {first_line(error)}") from None
    for name in _LIVE_TABLES:
        if name in data:
            backend_options(name, data[name], str(path))
    try:
        SimConfig.from_dict(sim_tables(data))
    except (TypeError, ValueError) as error:
        raise BackendError(f"{path}: {error}") from None
    return data


def sim_tables(config: Mapping) -> dict:
    """The part of a rig config that configures the simulated rig."""
    return {k: v for k, v in config.items() if k not in _LIVE_TABLES}


def _type_problem(value: object, hint: object) -> str:
    """'' when value fits the annotation, else what it should be (for the error message)."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        options = [h for h in typing.get_args(hint) if h is not type(None)]
        return "" if value is None else _type_problem(value, options[0])
    if hint is bool:
        return "" if isinstance(value, bool) else "true or false"
    if hint is int:
        return "" if isinstance(value, int) and not isinstance(value, bool) else "an integer"
    if hint is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        return "" if ok else "a number"
    if hint is str:
        return "" if isinstance(value, str) else "a string"
    if typing.get_origin(hint) is dict:
        _, value_type = typing.get_args(hint)
        if isinstance(value, Mapping) and not any(_type_problem(v, value_type) for v in value.values()):
            return ""
        return f"a table of {_type_problem(object(), value_type).split(' ', 1)[1]} values"
    raise TypeError(f"options field annotation {hint!r} is not supported")


# The `rig record` flag that takes each role's spec, for the advice in a wrong-role error.
_ROLE_FLAGS = {Role.RS: "--rs", Role.EVENTS: "--ev"}


def _role_words(role: Role) -> str:
    return "an RS camera" if role is Role.RS else "an event camera"


def _load(target: str) -> Callable | type:
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)
