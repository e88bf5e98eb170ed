"""The gains form of one controller: its pydantic gains model's JSON schema (names,
descriptions with units, bounds) and the values the service started it with.

The schema comes from the installed package (`ehss_rt.controllers.gains_model`, the
very model the service validates `set_gains` against); the values are what
`make_controller` builds from the service's own configuration (its `config` reply), so
they match the running service when console and service are the same version. Gains
changed at run time show up in the `set_gains` reply, which the page puts in the form.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ehss_rt.channel.client import ChannelError

if TYPE_CHECKING:
    from ehss_rt.host.console.link import ServiceLink


def gains_form(link: ServiceLink, name: str) -> dict[str, Any]:
    from ehss_rt.config import ConfigError, config_from_dict
    from ehss_rt.controllers import gains_model, make_controller

    try:
        model = gains_model(name)
    except ValueError as exc:
        raise ChannelError("unknown_controller", str(exc)) from None
    values: dict[str, Any] = {}
    source = "model defaults"
    try:
        config = config_from_dict(link.ro.request("config", timeout=1.0), "service config")
        ctrl = make_controller(name, config, config.loop.period)
        values = ctrl.gains.model_dump()
        source = getattr(ctrl, "gains_source", "service config")
    except (ChannelError, ConfigError, ValueError, AttributeError) as exc:
        source = f"model defaults (service config unavailable: {exc})"
    return {"controller": name, "schema": model.model_json_schema(), "values": values,
            "source": source}
