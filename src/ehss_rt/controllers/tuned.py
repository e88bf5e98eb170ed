"""Gains tuned for one rig, as configuration: ``[controller.tuned]`` and the TOML fragment
`ehss-rt tune` writes next to the rig's config.

The ``-tuned`` laws (pid-tuned, dsc-tuned, nn-tuned, proposed-tuned) take their gains
from ``[controller.tuned.pid]`` / ``[controller.tuned.dsc]`` when the config has them;
otherwise from the package's stored gains (ehss_rt/data/tuned_gains.json), which were
tuned on the paper's plant and stay the defaults for it.

The config names the fragment with ``[controller] tuned_gains = "FILE"`` (relative to
the config file). `load_config` lays the fragment's ``[controller.tuned]`` under the
config's own (a key written in the config itself wins); a fragment that is named but not
written yet leaves the package's gains in use, and the law's ``gains_source`` says so.
`ehss-rt identify --out` sets ``tuned_gains`` in the config it writes, and `ehss-rt tune
--config FILE` writes the fragment that key names, so serve reads the gains without a
copy by hand.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from ehss_rt.controllers.gains import TunedGains

if TYPE_CHECKING:
    from ehss_rt.config import Config

TUNED_SUFFIX = ".tuned.toml"  # `<config stem>.tuned.toml`: tune's default fragment name


def fragment_path(config_path: str | Path, tuned_gains: str = "") -> Path:
    """Where a config's fragment lives: `tuned_gains` relative to the config file, or
    `<config stem>.tuned.toml` beside it."""
    p = Path(config_path)
    return p.parent / (tuned_gains or p.stem + TUNED_SUFFIX)


def merge_fragment(data: dict[str, Any], config_path: Path) -> dict[str, Any]:
    """The config's TOML data with the fragment its ``[controller] tuned_gains`` names
    laid under its own ``[controller.tuned]`` (module docstring). Raises ConfigError on
    a fragment that is not valid or holds anything but ``[controller.tuned]``."""
    from ehss_rt.config import ConfigError, read_toml

    ctrl = data.get("controller")
    if not isinstance(ctrl, dict):
        return data
    name = ctrl.get("tuned_gains")
    if not name or not isinstance(name, str):
        return data
    frag_path = fragment_path(config_path, name)
    if not frag_path.exists():
        return data  # not tuned yet: the package's gains, and gains_source says so
    frag = read_toml(frag_path)
    extra = set(frag) - {"controller"} or set(frag.get("controller", {})) - {"tuned"}
    if extra:
        raise ConfigError(f"{frag_path}: a tuned-gains fragment holds only "
                          f"[controller.tuned], not {sorted(extra)}")  # fmt: skip
    tuned = frag.get("controller", {}).get("tuned", {})
    own = ctrl.get("tuned", {})
    merged = {**tuned, **own}
    for key in ("pid", "dsc"):
        if isinstance(tuned.get(key), dict) and isinstance(own.get(key), dict):
            merged[key] = {**tuned[key], **own[key]}
    out = dict(data)
    out["controller"] = {**ctrl, "tuned": merged}
    return out


def missing_note(config: Config) -> str:
    """'' or why the config's named fragment gave no gains (for gains_source)."""
    name = config.controller.tuned_gains
    if name and config.controller.tuned.pid is None and config.controller.tuned.dsc is None:
        return f"; [controller] tuned_gains = {name!r} not written yet (ehss-rt tune --config)"
    return ""


def write_fragment(path: Path, gains: dict[str, dict[str, Any]], made_by: str,
                   comment: list[str]) -> Path:  # fmt: skip
    """Write (or update: other laws' sections are kept) a fragment with the given
    ``[controller.tuned.<law>]`` sections, validated before anything is written."""
    import tomllib

    import tomli_w

    old: dict[str, Any] = {}
    if path.exists():
        try:
            old = tomllib.loads(path.read_text()).get("controller", {}).get("tuned", {})
        except tomllib.TOMLDecodeError:
            old = {}
    tuned = {k: v for k, v in old.items() if k in ("pid", "dsc")}
    tuned.update(gains)
    section = TunedGains.model_validate({"made_by": made_by, **tuned})
    body = {"controller": {"tuned": section.model_dump(exclude_none=True)}}
    head = "".join(f"# {line}\n" for line in comment)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(head + tomli_w.dumps(body))
    return path
