"""The reference pages, generated from the code at docs build time (never typed twice).

- configuration keys: every field of the pydantic models of ``ehss_rt.config.Config``, and
  of each rig backend's ``[rig.options]`` model (found through the ``ehss_rt.rigs`` entry
  points) and the rig emulators' ``[rig.options.emulator]`` models;
- the command line: every subcommand and option of the ``ehss-rt`` and ``ehss-host``
  argument parsers;
- the host link: the request types, the service's operations, the error codes, the
  telemetry fields, the lifecycle states, the fault codes and the controllers.

Each ``*_entries()`` function returns what its page lists, so the tests can check that
every key, command, option, operation and code has an entry with a description.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import io
import re
import tokenize
import types
import typing
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

# ------------------------------------------------------------------ config keys -------

# Option models that are not reached from Config's fields: read by a rig backend or a rig
# emulator from a dict section. The backends are found through their entry points (each
# backend module's *RigOptions model); the emulators are named here.
EMULATOR_MODELS = {
    "can": "ehss_sim.can_emulator:EmulatorOptions",
    "canopen": "ehss_sim.canopen_emulator:CanopenEmulatorOptions",
}
_UNIT = re.compile(r"\[([^\]]+)\]")


@dataclass(frozen=True)
class Key:
    section: str  # e.g. "supervisor", "rig.options (can)"
    name: str  # dotted path below the section
    type: str
    default: str
    unit: str
    bounds: str
    description: str

    @property
    def path(self) -> str:
        return f"{self.section}.{self.name}"


def _load(spec: str) -> Any:
    mod, _, attr = spec.partition(":")
    return getattr(importlib.import_module(mod), attr)


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return " \\| ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " \\| ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is typing.Annotated:
        return _type_name(typing.get_args(tp)[0])
    if origin is not None:
        args = ", ".join(_type_name(a) for a in typing.get_args(tp))
        name = getattr(origin, "__name__", str(origin))
        return f"{name}[{args}]" if args else name
    if tp is type(None):
        return "None"
    return getattr(tp, "__name__", str(tp).replace("typing.", ""))


def _bounds(info: FieldInfo) -> str:
    sym = {"gt": ">", "ge": ">=", "lt": "<", "le": "<=", "min_length": "len >=",
           "max_length": "len <=", "multiple_of": "multiple of"}
    out = []
    for m in info.metadata:
        for attr, s in sym.items():
            v = getattr(m, attr, None)
            if v is not None:
                out.append(f"{s} {v:g}" if isinstance(v, float) else f"{s} {v}")
    return ", ".join(out)


def _show(v: Any) -> str:
    if isinstance(v, BaseModel):
        return "(section)"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "(none)"
    return repr(v).replace("|", "\\|")


def _default(info: FieldInfo) -> Any:
    if info.default_factory is not None:
        try:
            return info.default_factory()  # type: ignore[call-arg]
        except TypeError:
            return PydanticUndefined
    return info.default


# a unit the name carries (the code's convention: rate_hz, timeout_s, spin_us, max_mb, ...)
_SUFFIX_UNITS = (("_per_s", "1/s"), ("_us", "us"), ("_ms", "ms"), ("_s", "s"), ("_hz", "Hz"),
                 ("_mb", "MB"), ("_pct", "%"), ("_m", "m"), ("_v", "V"))


def _unit(name: str, desc: str, extra: dict[str, Any]) -> str:
    if extra.get("unit"):
        return str(extra["unit"])
    found = [u for u in _UNIT.findall(desc)
             if u.split(".")[0] not in _sections() and len(u) <= 12 and not set(u) & set("',")]
    if found:
        return found[-1]
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def _sections() -> set[str]:
    """The config's section names: a `[loop]` in a description names a section, not a
    unit."""
    from ehss_rt.config import Config

    return set(Config.model_fields)


def _sub_model(tp: Any) -> type[BaseModel] | None:
    if inspect.isclass(tp) and issubclass(tp, BaseModel):
        return tp
    return None


def model_keys(model: type[BaseModel], section: str, prefix: str = "",
               instance: BaseModel | None = None) -> list[Key]:
    """Every leaf field of `model`, nested models flattened into dotted names; defaults
    from `instance` (the parent's default of this section) where there is one."""
    if instance is None:
        try:
            instance = model()
        except ValueError:  # a section with required keys
            instance = None
    keys: list[Key] = []
    for name, info in model.model_fields.items():
        value = getattr(instance, name) if instance is not None else _default(info)
        sub = _sub_model(info.annotation)
        if sub is not None:
            keys += model_keys(sub, section, f"{prefix}{name}.",
                               value if isinstance(value, BaseModel) else None)
            continue
        desc = (info.description or "").strip()
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        shown = "(required)" if value is PydanticUndefined else _show(value)
        keys.append(Key(section, prefix + name, _type_name(info.annotation), shown,
                        _unit(name, desc, extra), _bounds(info), desc))
    return keys


def backend_models() -> dict[str, type[BaseModel]]:
    """Each rig backend's ``[rig.options]`` model: its module's ``*RigOptions`` class."""
    out: dict[str, type[BaseModel]] = {}
    for ep in sorted(entry_points(group="ehss_rt.rigs"), key=lambda e: e.name):
        cls = ep.load()
        mod = importlib.import_module(cls.__module__)
        found = [v for k, v in vars(mod).items()
                 if k.endswith("RigOptions") and _sub_model(v) is not None]
        if found:
            out[ep.name] = max(found, key=lambda m: len(m.model_fields))
    return out


def config_sections() -> list[tuple[str, str, type[BaseModel]]]:
    """(section, title, model) for every section the reference lists, in order."""
    from ehss_rt.config import Config

    out: list[tuple[str, str, type[BaseModel]]] = []
    for name, info in Config.model_fields.items():
        sub = _sub_model(info.annotation)
        if sub is not None:
            out.append((name, f"[{name}]", sub))
    for backend, model in backend_models().items():
        out.append((f"rig.options ({backend})", f'[rig.options] with backend = "{backend}"',
                    model))
    for backend, spec in EMULATOR_MODELS.items():
        out.append((f"rig.options.emulator ({backend})",
                    f'[rig.options.emulator] of `ehss-rt rig-emulator`, backend "{backend}"',
                    _load(spec)))
    return out


def config_entries() -> list[Key]:
    return [k for sec, _, model in config_sections() for k in model_keys(model, sec)]


def _own_doc(obj: Any) -> str:
    """The class's own docstring, not one inherited (pydantic's BaseModel has one)."""
    d = vars(obj).get("__doc__") if inspect.isclass(obj) else inspect.getdoc(obj)
    return inspect.cleandoc(d) if d else ""


def _doc(model: type[BaseModel]) -> str:
    return _own_doc(model)


def config_page() -> str:
    out = ["# Configuration keys", "",
           "Every key of the one TOML file that `ehss-rt serve`, the offline studies and the "
           "rig emulator read, generated from the pydantic models that validate it: type, "
           "default, unit, bounds and description as the code has them. A key that is not "
           "listed is refused at start (`extra = forbid`), with one message naming it. "
           "Nested tables are written with dots (`[controller.pid]` `kp` is "
           "`pid.kp` in the `[controller]` table).", ""]
    for sec, title, model in config_sections():
        anchor = re.sub(r"[^a-z0-9]+", "-", sec.lower()).strip("-")
        out += [f"## `{title}` {{#{anchor}}}", ""]
        doc = _doc(model)
        if doc:
            out += [doc.replace("``", "`"), ""]
        out += ["| key | type | default | unit | bounds | description |",
                "|---|---|---|---|---|---|"]
        for k in model_keys(model, sec):
            out.append(f"| `{k.name}` | {k.type} | `{k.default}` | {k.unit} | {k.bounds} | "
                       f"{k.description.replace('|', '/')} |")
        out.append("")
    return "\n".join(out)


# ------------------------------------------------------------------ command line ------


@dataclass(frozen=True)
class Option:
    command: str  # e.g. "ehss-rt bench loop"
    flags: str  # "--seconds" or a positional's name
    help: str
    default: str


def _parsers() -> dict[str, argparse.ArgumentParser]:
    from ehss_rt.cli import build_parser as rt
    from ehss_rt.host.cli import build_parser as host

    return {"ehss-rt": rt(), "ehss-host": host()}


def _walk(prog: str, p: argparse.ArgumentParser, help_: str):
    yield prog, p, help_
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            helps = {c.dest: c.help or "" for c in a._choices_actions}
            for name, sub in a.choices.items():
                yield from _walk(f"{prog} {name}", sub, helps.get(name, ""))


def commands() -> list[tuple[str, argparse.ArgumentParser, str]]:
    """(full command, its parser, its one-line help) for every command and subcommand."""
    out = []
    for prog, parser in _parsers().items():
        out += list(_walk(prog, parser, parser.description or ""))
    return out


def _options(cmd: str, p: argparse.ArgumentParser) -> list[Option]:
    out = []
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction | argparse._HelpAction):
            continue
        flags = ", ".join(a.option_strings) or a.dest
        if a.metavar and a.option_strings:
            flags += f" {a.metavar}"
        elif a.option_strings and a.nargs != 0 and not isinstance(
                a, argparse._StoreConstAction | argparse._VersionAction):
            flags += f" {a.dest.upper()}"
        default = "" if a.default in (None, False, argparse.SUPPRESS) else repr(a.default)
        help_ = (a.help or "") % {"default": a.default, "prog": cmd} if a.help else ""
        if a.choices and not isinstance(a, argparse._SubParsersAction):
            help_ = (help_ + " " if help_ else "") + "one of: " + ", ".join(map(str, a.choices))
        out.append(Option(cmd, flags, help_, default))
    return out


def cli_entries() -> list[Option]:
    return [o for cmd, p, _ in commands() for o in _options(cmd, p)]


def cli_page() -> str:
    out = ["# Command line", "",
           "Every command and option of `ehss-rt` (the service, the studies, the "
           "benchmarks) and `ehss-host` (the host PC's side), generated from their argument "
           "parsers. `COMMAND --help` prints the same.", ""]
    for cmd, p, help_ in commands():
        depth = cmd.count(" ")
        out += [f"{'#' * min(2 + depth, 4)} `{cmd}`", ""]
        desc = (p.description or help_ or "").strip()
        if desc:
            out += [desc.replace("\n", " "), ""]
        opts = _options(cmd, p)
        if opts:
            out += ["| option | default | help |", "|---|---|---|"]
            for o in opts:
                out.append(f"| `{o.flags}` | {('`' + o.default + '`') if o.default else ''} | "
                           f"{o.help.replace('|', '/')} |")
            out.append("")
    return "\n".join(out)


# ------------------------------------------------------------------ host link ---------


def commented_names(src: str, name: str) -> dict[str, str]:
    """The strings of the tuple assigned to `name` in `src`, each with the comment beside
    it in the source (a string without one shares the comment before it, as the
    telemetry's `p1`/`p2` do)."""
    out: dict[str, str] = {}
    inside, last, pending = False, "", ""
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if not inside:
            inside = tok.type == tokenize.NAME and tok.string == name
        elif tok.type == tokenize.STRING:
            if pending:
                out[pending] = last
            pending = tok.string.strip("\"'")
        elif tok.type == tokenize.COMMENT and pending:
            last = tok.string.lstrip("# ").strip()
            out[pending] = last
            pending = ""
        elif tok.type == tokenize.OP and tok.string == ")":
            if pending:
                out[pending] = last
            break
    return out


def telemetry_fields() -> dict[str, str]:
    """TelemetryRing.FIELDS with the comment beside each in the source."""
    from ehss_rt.telemetry import TelemetryRing

    found = commented_names(inspect.getsource(TelemetryRing), "FIELDS")
    return {f: found.get(f, "") for f in TelemetryRing.FIELDS}


def fault_codes() -> dict[str, str]:
    """The supervisor's FAULT_CODES with the comment beside each in the source."""
    from ehss_rt import supervisor

    found = commented_names(inspect.getsource(supervisor), "FAULT_CODES")
    return {c: found.get(c, "") for c in supervisor.FAULT_CODES}


def _fields(model: type[BaseModel]) -> str:
    parts = []
    for k, f in model.model_fields.items():
        if k in ("v", "id", "type"):
            continue
        opt = "" if f.is_required() else "?"
        parts.append(f"`{k}{opt}`: {_type_name(f.annotation)}")
    return ", ".join(parts) or "(none)"


def host_link_entries() -> dict[str, dict[str, str]]:
    from ehss_rt.channel.messages import ERROR_CODES, REQUEST_MODELS
    from ehss_rt.commands import OPS
    from ehss_rt.controllers import REGISTRY
    from ehss_rt.supervisor import STATE_NAMES

    def doc(obj: Any) -> str:
        return _own_doc(obj).split("\n\n")[0].replace("\n", " ")

    return {
        "requests": {t: doc(m) or (OPS[t].summary if t in OPS else "")
                     for t, m in REQUEST_MODELS.items()},
        "operations": {n: op.summary for n, op in OPS.items()},
        "error_codes": dict(ERROR_CODES),
        "telemetry": telemetry_fields(),
        "states": {s: "" for s in STATE_NAMES},
        "faults": fault_codes(),
        "controllers": {n: doc(c) for n, c in REGISTRY.items()},
    }


def host_link_page() -> str:
    from ehss_rt.channel.messages import REQUEST_MODELS
    from ehss_rt.commands import OPS
    from ehss_rt.controllers import REGISTRY
    from ehss_rt.supervisor import FAULT_CODES, STATE_NAMES

    e = host_link_entries()
    out = ["# Host link tables", "",
           "Generated from the code: the request models of `ehss_rt.channel.messages`, the "
           "command table `ehss_rt.commands.OPS`, the error codes, the telemetry ring's "
           "fields, the supervisor's states and fault codes, and the controller registry. "
           "The message format and the semantics of each request are in the "
           "[protocol](../protocol.md).", "",
           "## Requests", "",
           "Fields marked `?` are optional. A service operation marked *claim* is "
           "accepted only from the client holding the claim.", "",
           "| type | fields | service operation | meaning |", "|---|---|---|---|"]
    for t, m in REQUEST_MODELS.items():
        op = OPS.get(t)
        opcol = ("claim" if op.claimed else "yes") if op else ""
        out.append(f"| `{t}` | {_fields(m)} | {opcol} | {e['requests'][t]} |")
    out += ["", "## Service operations", "",
            "`Service.call(op, **args)` in-process, and through the host link for those with "
            "a request type.", "",
            "| operation | claim | request type | summary |", "|---|---|---|---|"]
    for n, op in OPS.items():
        out.append(f"| `{n}` | {'yes' if op.claimed else ''} | "
                   f"{'`' + n + '`' if n in REQUEST_MODELS else ''} | {op.summary} |")
    out += ["", "## Error codes", "", "| code | meaning |", "|---|---|"]
    out += [f"| `{c}` | {m} |" for c, m in e["error_codes"].items()]
    out += ["", "## Telemetry fields", "",
            "One value per field and period, sent as columns (the [protocol](../protocol.md), "
            "section 6).", "", "| field | meaning |", "|---|---|"]
    out += [f"| `{f}` | {d} |" for f, d in e["telemetry"].items()]
    out += ["", "## Lifecycle states (telemetry `state`)", "", "| index | state |", "|---|---|"]
    out += [f"| {i} | `{s}` |" for i, s in enumerate(STATE_NAMES)]
    out += ["", "## Fault codes (telemetry `fault`)", "",
            "What each one means and which reaction it gets: "
            "[the service's page](../service.md#lifecycle).", "",
            "| index | code | meaning |", "|---|---|---|"]
    out += [f"| {i} | `{c}` | {e['faults'][c] or ('no fault' if i == 0 else '')} |"
            for i, c in enumerate(FAULT_CODES)]
    out += ["", "## Controllers", "",
            "Their gains are the `[controller.<law>]` keys of the "
            "[configuration reference](config.md#controller).", "",
            "| name | law |", "|---|---|"]
    out += [f"| `{n}` | {e['controllers'][n]} |" for n in REGISTRY]
    return "\n".join(out) + "\n"


def pages() -> dict[str, str]:
    """reference/<file>.md -> Markdown, for the docs build."""
    return {"reference/config.md": config_page(), "reference/cli.md": cli_page(),
            "reference/host-link.md": host_link_page()}
