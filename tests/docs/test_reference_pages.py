"""The generated reference covers everything the code defines: every config key, every
CLI command and option, every host-link request, operation and error code, every
telemetry field and fault code, each with a description. The checks walk the code on
their own (the default config's dump, the parsers' actions, the source's raise sites), so
a key, option or code that the generator misses fails here, and so does one added
without a description."""

from __future__ import annotations

import argparse
import ast
import re
from importlib.metadata import entry_points
from pathlib import Path

import pytest
import reference  # tools/docgen, see conftest.py

ROOT = Path(__file__).resolve().parents[2]


def _leaf_paths(obj: object, prefix: str = "") -> set[str]:
    if isinstance(obj, dict) and obj and all(isinstance(k, str) for k in obj):
        out: set[str] = set()
        for k, v in obj.items():
            out |= _leaf_paths(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {prefix + k}
        return out
    return {prefix.rstrip(".")}


def _section(page: str, title: str) -> str:
    """The text of one `## ...` section of a generated page."""
    start = page.index(title)
    end = page.find("\n## ", start + 1)
    return page[start:] if end < 0 else page[start:end]


def _rows(section: str) -> set[str]:
    return set(re.findall(r"^\| `([^`]+)` \|", section, re.M))


def test_every_config_key_of_the_default_config_has_a_row():
    from ehss_rt.config import Config

    page = reference.config_page()
    dump = Config().model_dump()
    missing = []
    for sec, value in dump.items():
        if sec == "rig":
            continue  # [rig] options are per backend: next test
        rows = _rows(_section(page, f"## `[{sec}]`"))
        missing += [f"{sec}.{p}" for p in _leaf_paths(value) if p not in rows]
    assert not missing, f"config keys without a reference entry: {missing}"


def test_every_rig_backend_and_its_options_have_rows():
    page = reference.config_page()
    backends = sorted(ep.name for ep in entry_points(group="ehss_rt.rigs"))
    assert {"sim", "can", "canopen"} <= set(backends)
    models = reference.backend_models()
    missing = []
    for name in backends:
        assert name in models, f"rig backend {name!r} has no *RigOptions model in its module"
        title = f'## `[rig.options] with backend = "{name}"`'
        rows = _rows(_section(page, title))
        for key in models[name].model_fields:
            if not any(r == key or r.startswith(key + ".") for r in rows):
                missing.append(f"{name}: {key}")
    assert not missing, f"rig options without a reference entry: {missing}"


def test_every_config_entry_has_a_description():
    keys = reference.config_entries()
    assert len(keys) > 200
    bare = [k.path for k in keys if not k.description]
    assert not bare, f"config keys without a description (add Field(description=...)): {bare}"


def test_a_unit_is_taken_from_the_description_or_the_name_and_never_from_a_section():
    by = {k.path: k for k in reference.config_entries()}
    assert by["supervisor.velocity_trip"].unit == "m/s"  # [m/s] in its description
    assert by["loop.spin_us"].unit == "us"  # its name
    assert by["rig.options (sim).mode"].unit == ""  # "[loop] mode" names a section


def _parsers() -> dict[str, argparse.ArgumentParser]:
    from ehss_rt.cli import build_parser as rt
    from ehss_rt.host.cli import build_parser as host

    return {"ehss-rt": rt(), "ehss-host": host()}


def _all_commands() -> list[tuple[str, argparse.ArgumentParser, str | None]]:
    out = []
    todo = [(name, p, p.description) for name, p in _parsers().items()]
    while todo:
        cmd, p, help_ = todo.pop()
        out.append((cmd, p, help_))
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                helps = {c.dest: c.help for c in a._choices_actions}
                todo += [(f"{cmd} {n}", sub, helps.get(n)) for n, sub in a.choices.items()]
    return out


def test_every_command_and_option_is_listed_with_its_help():
    page = reference.cli_page()
    commands = _all_commands()
    assert len(commands) > 20
    missing, bare = [], []
    for cmd, p, help_ in commands:
        heading = re.search(rf"^#+ `{re.escape(cmd)}`$", page, re.M)
        if heading is None:
            missing.append(cmd)
            continue
        if not (help_ or p.description):
            bare.append(cmd)
        end = page.find("\n#", heading.end())
        body = page[heading.end(): end if end > 0 else None]
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction | argparse._HelpAction):
                continue
            name = a.option_strings[0] if a.option_strings else a.dest
            if f"`{name}" not in body:
                missing.append(f"{cmd} {name}")
            elif not (a.help or a.choices):  # choices are listed as its entry
                bare.append(f"{cmd} {name}")
    assert not missing, f"not in the CLI reference: {missing}"
    assert not bare, f"commands or options without help text: {bare}"


def test_every_request_operation_and_error_code_is_listed():
    from ehss_rt.channel.messages import ERROR_CODES, REQUEST_MODELS
    from ehss_rt.commands import OPS

    page = reference.host_link_page()
    for title, names in (("## Requests", REQUEST_MODELS), ("## Service operations", OPS),
                         ("## Error codes", ERROR_CODES)):
        rows = _rows(_section(page, title))
        assert set(names) <= rows, f"{title}: not listed: {set(names) - rows}"
    entries = reference.host_link_entries()
    for kind in ("requests", "operations", "error_codes", "controllers"):
        bare = [n for n, d in entries[kind].items() if not d]
        assert not bare, f"{kind} without a description: {bare}"


def _raised_codes(path: Path) -> dict[str, str]:
    """code -> the function raising it, for every ServiceError / MessageError("code", ...)
    in `path`."""
    tree = ast.parse(path.read_text())
    out: dict[str, str] = {}

    def visit(node: ast.AST, func: str) -> None:
        for child in ast.iter_child_nodes(node):
            name = child.name if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef) \
                else func
            if (isinstance(child, ast.Call) and isinstance(child.func, ast.Name)
                    and child.func.id in ("ServiceError", "MessageError") and child.args
                    and isinstance(child.args[0], ast.Constant)
                    and isinstance(child.args[0].value, str)):
                out.setdefault(child.args[0].value, f"{path.name}:{name}")
            visit(child, name)

    visit(tree, "<module>")
    return out


def test_every_error_code_a_client_can_get_is_documented():
    """A ServiceError / MessageError raised on the request path reaches a client as an
    error reply, so its code must be one of ERROR_CODES (the reference's table). Those of
    `Service.start` are start-up failures, which `ehss-rt serve` prints as it exits; no
    client is connected then."""
    from ehss_rt.channel.messages import ERROR_CODES

    raised: dict[str, str] = {}
    for path in (ROOT / "src").rglob("*.py"):
        raised.update(_raised_codes(path))
    assert len(raised) > 10, "found few raise sites: the scan no longer matches the code"
    startup = {c for c, where in raised.items() if where == "service.py:start"}
    assert startup, "Service.start raises no coded error any more: revisit this test"
    undocumented = sorted(c for c in set(raised) - startup if c not in ERROR_CODES)
    assert not undocumented, f"error codes raised but not in ERROR_CODES: {undocumented}"


def test_every_telemetry_field_and_fault_code_has_a_meaning():
    from ehss_rt.supervisor import FAULT_CODES
    from ehss_rt.telemetry import TelemetryRing

    entries = reference.host_link_entries()
    assert list(entries["telemetry"]) == list(TelemetryRing.FIELDS)
    bare = [f for f, d in entries["telemetry"].items() if not d]
    assert not bare, f"telemetry fields without a comment in TelemetryRing.FIELDS: {bare}"
    assert list(entries["faults"]) == list(FAULT_CODES)
    bare = [c for c, d in list(entries["faults"].items())[1:] if not d]  # [0] is "no fault"
    assert not bare, f"fault codes without a comment in FAULT_CODES: {bare}"
    page = reference.host_link_page()
    for f in TelemetryRing.FIELDS:
        assert f"| `{f}` |" in page
    for c in FAULT_CODES:
        assert f"| `{c}` |" in page


def test_commented_names_reads_each_string_with_its_comment():
    src = 'X = (\n    "a",  # first\n    "b",\n    "c",  # third [m]\n)\nY = ("z",)\n'
    assert reference.commented_names(src, "X") == {"a": "first", "b": "first",
                                                   "c": "third [m]"}


@pytest.mark.parametrize("page", ["reference/config.md", "reference/cli.md",
                                  "reference/host-link.md"])
def test_the_reference_pages_are_generated(page):
    text = reference.pages()[page]
    assert text.startswith("# ")
    assert "|---|" in text
