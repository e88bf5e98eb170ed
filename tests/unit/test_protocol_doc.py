"""docs/protocol.md says what the code does: its request tables list exactly the
request types, its error table exactly the error codes, its telemetry table exactly the
telemetry fields, its tables of section 6.2 exactly the state, fault and controller
names, the `hello` row exactly hello's keys, the `select_controller` row exactly the
laws the host link offers, and the `[channel]` table exactly the channel's keys. Any
difference fails, naming it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ehss_rt.channel.config import ChannelConfig
from ehss_rt.channel.messages import ERROR_CODES, REQUEST_MODELS
from ehss_rt.channel.server import HOST_REFUSED_LAWS, ChannelServer
from ehss_rt.config import Config
from ehss_rt.service import Service
from ehss_rt.telemetry import CONTROLLER_NAMES, FAULT_CODES, STATE_NAMES, TelemetryRing

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def _section(title: str) -> str:
    text = DOC.read_text()
    i = text.index(title)
    level = len(title) - len(title.lstrip("#"))  # up to the next heading as high
    nxt = re.search(rf"^#{{2,{level}}} ", text[i + len(title):], re.M)
    return text[i: i + len(title) + (nxt.start() if nxt else len(text))]


def _first_column(text: str) -> list[str]:
    """The backticked names of each table row's first cell."""
    out: list[str] = []
    for line in text.splitlines():
        if line.startswith("| `"):
            out += re.findall(r"`([^`]+)`", line.split("|")[1])
    return out


def _listed(text: str, name: str) -> list[str]:
    """A `* `name`: `a, b, c`` bullet of section 6.2, as a list."""
    m = re.search(rf"\* `{name}`: `([^`]+)`", text)
    assert m, f"docs/protocol.md 6.2 has no {name} list"
    return [v.strip() for v in m.group(1).split(",")]


def test_request_tables_list_every_request_type() -> None:
    doc = _first_column(_section("## 4. Requests"))
    assert sorted(doc) == sorted(REQUEST_MODELS)


def test_error_table_lists_every_error_code() -> None:
    doc = _first_column(_section("## 7. Error codes"))
    assert len(doc) == len(set(doc)), "an error code listed twice"
    assert sorted(doc) == sorted(ERROR_CODES)


def test_telemetry_table_lists_every_field() -> None:
    doc = _first_column(_section("### 6.1 Batches"))
    fields = [f for f in doc if f not in ("p1", "p2")] + (["p1", "p2"] if "p1" in doc else [])
    assert sorted(fields) == sorted(TelemetryRing.FIELDS)


def test_tables_of_6_2_are_the_code_tables() -> None:
    text = _section("### 6.2 Tables")
    assert _listed(text, "state_names") == list(STATE_NAMES)
    assert _listed(text, "fault_codes") == list(FAULT_CODES)
    assert _listed(text, "controller_names") == list(CONTROLLER_NAMES)


@pytest.fixture(scope="module")
def hello() -> dict[str, object]:
    return ChannelServer(Service(Config()), ChannelConfig())._hello(b"doc-test")


def test_hello_row_names_every_key_of_hello(hello: dict[str, object]) -> None:
    row = next(line for line in _section("### Read-only").splitlines()
               if line.startswith("| `hello` |"))
    reply = row.split("|")[3]
    top = re.sub(r"\{[^}]*\}", "", reply)  # keys of nested maps are not hello's
    doc = set(re.findall(r"`([a-z_]+)`", top)) - {"hold", "deactivate"}
    assert doc == set(hello), f"documented only: {doc - set(hello)}; " \
        f"undocumented: {set(hello) - doc}"
    limits = re.search(r"`limits` `\{([^}]*)\}`", reply)
    assert limits and {k.strip() for k in limits.group(1).split(",")} == set(
        hello["limits"])  # type: ignore[arg-type]


def test_select_controller_row_lists_the_laws_offered() -> None:
    row = next(line for line in _section("### Commands").splitlines()
               if line.startswith("| `select_controller` |"))
    offered = re.search(r"\(([^)]*)\)", row.split("|")[2])
    assert offered
    doc = re.findall(r"`([^`]+)`", offered.group(1))
    assert sorted(doc) == sorted(c for c in CONTROLLER_NAMES
                                 if c not in HOST_REFUSED_LAWS | {"hold"})


def test_channel_config_table_lists_every_key() -> None:
    doc = _first_column(_section("## 9. `[channel]` configuration"))
    assert sorted(doc) == sorted(ChannelConfig.model_fields)


def test_activate_on_an_active_axis_is_documented_with_hold_x() -> None:
    row = next(line for line in _section("### Commands").splitlines()
               if line.startswith("| `activate` |"))
    assert "already active, the same reply" in row and "hold_x" in row
