"""`ehss-rt config check FILE` (arguments in ehss_rt.cli.config): validate a config and
print the effective one, every key with its value, the ones the file does not set marked
``# default``.

On a real rig (any backend but ``sim``) the keys of REQUIRED describe the machine: the
defaults are the paper's simulated axis and wrong for any other. Each is marked
``REQUIRED`` when the file leaves it at its default, with how to size it, and the check
fails (exit 1). A backend's ``[rig.options]`` are printed with that backend's defaults
(its options model: ``options_model`` on the backend class, else the one pydantic model
named ``*RigOptions`` in the backend's module).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import BaseModel, ValidationError

from ehss_rt.config import Config, ConfigError
from ehss_rt.errors import first_error

# key -> unit and how to size it; the rig templates (deploy/rig-*.toml) say the same
REQUIRED: dict[str, str] = {
    "rig.position_offset": "[m] the sensor's reading with the piston at mid-stroke",
    "rig.position_sign": "+1 / -1: does the reading grow when chamber 1 (p1) fills? "
    "(commission check measures it)",
    "rig.valve_polarity": "+1 / -1: does a positive command fill chamber 1? "
    "(commission check measures it)",
    "rig.options.u_full_scale": "[V] the controller's u that is 100 % spool (valve data sheet)",
    "nominal.A": "[m^2] piston area (annulus on the rod side: see docs/commissioning.md)",
    "nominal.Vt": "[m^3] both chambers plus the lines to the valve",
    "nominal.m": "[kg] moving mass: piston, rod, fixture, specimen",
    "nominal.Ps": "[Pa] supply pressure",
    "nominal.Ksv": "[m/V] valve gain: rated flow Q_n at rated drop dp_n gives "
    "Ksv = Q_n / (Cd w u_full_scale sqrt(dp_n / rho)) (identify refines it)",
    "supervisor.stroke_min": "[m] lower end of the working range in x (end stop + margin)",
    "supervisor.stroke_max": "[m] upper end of the working range in x (end stop - margin)",
    "supervisor.stroke_margin": "[m] measured x may exceed the range by this before a trip; "
    "keep stroke +- margin inside the end stops",
    "supervisor.velocity_max": "[m/s] largest trajectory velocity: at most 0.5-0.8 x the "
    "no-load speed Q_rated / A",
    "supervisor.velocity_trip": "[m/s] measured speed that trips: above velocity_max, below "
    "Q_rated / A (the valve fully open)",
    "supervisor.pressure_min": "[Pa] lowest valid p1, p2: a little below tank (sensor offset)",
    "supervisor.pressure_max": "[Pa] highest valid p1, p2: a little above supply",
}


@dataclass
class Report:
    text: str  # the effective config, TOML with the marks as comments
    defaults: list[str]  # keys the file does not set (and that have a default value)
    missing: list[str]  # REQUIRED keys left at their default on a real rig


def _fmt(value: Any) -> str:
    """A TOML value on one line (tables inline)."""
    if isinstance(value, dict):
        items = ", ".join(f"{_key(k)} = {_fmt(v)}" for k, v in value.items())
        return "{ " + items + " }" if items else "{}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return tomli_w.dumps({"k": value}).strip()[len("k = ") :]


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else _fmt(k)


def options_model(backend: str) -> type[BaseModel] | None:
    """The backend's ``[rig.options]`` model (module docstring), None if not found."""
    from ehss_rt.rig import load_backend

    try:
        cls = load_backend(backend)
    except (ValueError, ImportError):
        return None
    explicit = getattr(cls, "options_model", None)
    if isinstance(explicit, type) and issubclass(explicit, BaseModel):
        return explicit
    mod = sys.modules.get(cls.__module__)
    found = [v for v in vars(mod).values() if isinstance(v, type) and issubclass(v, BaseModel)
             and v.__name__.endswith("RigOptions")] if mod else []  # fmt: skip
    return found[0] if len(found) == 1 else None


def check(cfg: Config, user: dict[str, Any]) -> Report:
    """The effective config of `cfg` (validated from the file's data `user`)."""
    real = cfg.rig.backend != "sim"
    lines: list[str] = []
    defaults: list[str] = []
    unset: list[str] = []
    missing: list[str] = []

    def leaf(path: str, name: str, value: Any, given: dict[str, Any], desc: str) -> None:
        is_set = name in given
        note = "" if is_set else "default"
        if not is_set and value is None:
            unset.append(path)  # an optional key (None): nothing a file could write out
        elif not is_set:
            defaults.append(path)
            if real and path in REQUIRED:
                missing.append(path)
                note = f"default, REQUIRED on a real rig: {REQUIRED[path]}"
        tail = "  # " + "; ".join(x for x in (note, desc) if x) if (note or desc) else ""
        if value is None:
            lines.append(f"# {name} = (not set){tail}")
        else:
            lines.append(f"{name} = {_fmt(value)}{tail}")

    def section(path: str, model: BaseModel, given: dict[str, Any]) -> None:
        subs: list[tuple[str, BaseModel, dict[str, Any]]] = []
        for name, field in type(model).model_fields.items():
            value = getattr(model, name)
            key = f"{path}.{name}" if path else name
            sub_given = given.get(name) if isinstance(given.get(name), dict) else {}
            assert isinstance(sub_given, dict)
            if isinstance(value, BaseModel):
                subs.append((key, value, sub_given))
            elif key == "rig.options" and (om := options_model(cfg.rig.backend)) is not None:
                try:
                    subs.append((key, om.model_validate(value), sub_given))
                except ValidationError as exc:
                    where, msg = first_error(exc, "rig.options")
                    raise ConfigError(f"{where}: {msg}") from None
            else:
                leaf(key, name, _plain(value), given, field.description or "")
        for key, value, sub_given in subs:
            lines.append("")
            lines.append(f"[{key}]")
            section(key, value, sub_given)

    section("", cfg, user)
    head = [f"# effective config ({'real rig: ' + cfg.rig.backend if real else 'simulated rig'})",
            "# '# default' marks a value the file does not set"]  # fmt: skip
    return Report("\n".join(head + lines).strip() + "\n", defaults, missing)


def _plain(value: Any) -> Any:
    if isinstance(value, BaseModel):
        return value.model_dump(exclude_none=True)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def run(args: argparse.Namespace) -> int:
    from ehss_rt.config import load_config, read_toml
    from ehss_rt.controllers.tuned import merge_fragment

    path = Path(args.file)
    cfg = load_config(path)  # a ConfigError here: exit 2 with the key (cli.main)
    rep = check(cfg, merge_fragment(read_toml(path), path))
    if not args.quiet:
        print(rep.text, end="")
    n = len(rep.defaults)
    if rep.missing:
        print(f"ehss-rt config check: {path}: valid, but {len(rep.missing)} REQUIRED key(s) "
              f"left at the simulator's defaults: {', '.join(rep.missing)}",
              file=sys.stderr)  # fmt: skip
        return 1
    print(f"ehss-rt config check: {path}: valid; {n} value(s) from defaults", file=sys.stderr)
    return 0
