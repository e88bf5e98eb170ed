"""The results pages, made from the benchmarks' and studies' stored JSON.

Each docs/results/data/NAME.json is what tools/docgen/run_bench.py stored: the command,
its date, commit and machine, and the command's own `--json` output. `pages()` turns
each into the Markdown of results/NAME.md: the run's facts, its targets, its figures, and
(where the page has one) the findings and the earlier, longer runs carried over from
before the results were generated (tools/docgen/carried/NAME.md, stated as such).
Nothing here computes a result: it only lays out what the command printed.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "docs" / "results" / "data"
HERE = Path(__file__).resolve().parent

# page name -> (title, what the benchmark does); the order of the results index
PAGES: dict[str, tuple[str, str]] = {
    "compare": ("The paper's comparison",
                "Every reference of the paper x every controller x the nominal and the "
                "uncertain scenario, each a closed loop at 1 kHz on the simulated plant "
                "(`ehss-rt compare`)."),
    "robustness": ("Robustness over a family of plants",
                   "Every controller on every reference over plants drawn around the "
                   "paper's, with the controllers keeping the paper's nominal model "
                   "(`ehss-rt robustness`)."),
    "commissioned": ("Commissioned vs family-robust gains",
                     "Per plant drawn from the robustness box: identify -> tune on the "
                     "identified model -> verify on the true plant, against proposed-robust's "
                     "family gains on the same plant (`ehss-rt commissioned-vs-robust`)."),
    "loop": ("The 1 kHz loop",
             "The proposed controller on the real-time simulated rig, interleaved with the "
             "bare timing floor of the same machine in the same run (`ehss-rt bench loop`)."),
    "can": ("CAN (DBC frames)",
            "`ehss-rt serve` and `ehss-rt rig-emulator` as two processes over python-can "
            "udp_multicast in a private network namespace, against a raw python-can echo "
            "measured in the same run (`ehss-rt bench can`)."),
    "canopen": ("CANopen (CiA 408 / 406 / 404)",
                "The CANopen profile of the CAN benchmark: the canopen library's bring-up, "
                "then the cyclic path, against a raw echo in the same run "
                "(`ehss-rt bench can --profile canopen`)."),
    "fuzz": ("Fuzzing the host link and the CAN driver",
             "Fuzzed host-link requests from another process while the axis tracks, then "
             "fuzzed CAN frames into the driver (`ehss-rt bench fuzz`)."),
    "faults": ("Fault matrix",
               "Each fault injected through a real seam while the axis tracks; periods to "
               "the safe output, the latched code, reset and recovery (`ehss-rt bench "
               "faults`)."),
    "soak": ("Soak",
             "Service, CAN rig emulator, recorder and commander together for minutes in a "
             "private network namespace (`ehss-rt bench soak`)."),
    "identification": ("Identification over sampled plants",
                       "Plants drawn from the robustness box, each identified through the "
                       "service from one experiment, then the proposed law on the "
                       "identified nominal (`bench/identify_box.py`)."),
}

# The paper's Tables 1-2 (Wan, Yue, Fu 2022): M_e / mu / sigma; the square "normalised".
PAPER = {
    "sim-multisine": {"pid": (0.5252, 0.1594, 0.1124), "dsc": (0.3855, 0.1260, 0.0905),
                      "nn": (0.3243, 0.1006, 0.0719), "proposed": (0.2515, 0.0762, 0.0570)},
    "sim-square": {"pid": (0.0131, 0.0040, 0.0028), "dsc": (0.0096, 0.0032, 0.0023),
                   "nn": (0.0081, 0.0025, 0.0018), "proposed": (0.0063, 0.0019, 0.0014)},
}
PAPER_NAMES = {"pid": "PID", "dsc": "Backstepping (DSC)", "nn": "NN", "proposed": "Proposed"}
REF_ORDER = ("sim-multisine", "sim-square", "exp-sine", "exp-square", "exp-multisine")
PCTL = ("min", "mean", "p50", "p90", "p95", "p99", "p999", "max")


def load(name: str) -> dict[str, Any] | None:
    p = DATA / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def runs(name: str) -> list[tuple[str, dict[str, Any]]]:
    """The stored runs of one page: NAME.json first, then its variants NAME--VARIANT.json
    (the same benchmark with other options, e.g. under SCHED_FIFO), as (variant, run)."""
    out = []
    main = load(name)
    if main is not None:
        out.append(("", main))
    for p in sorted(DATA.glob(f"{name}--*.json")):
        out.append((p.stem.split("--", 1)[1], json.loads(p.read_text())))
    return out


def _demote(md: str) -> str:
    return re.sub(r"^(#{2,5}) ", r"#\1 ", md, flags=re.M)


def _fragment(kind: str, name: str) -> str:
    p = HERE / kind / f"{name}.md"
    return p.read_text() if p.exists() else ""


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v != v or v in (float("inf"), float("-inf")):
            return str(v)
        a = abs(v)
        if a == 0:
            return "0"
        if a >= 1e5 or a < 1e-3:
            return f"{v:.3g}"
        if a >= 100:
            return f"{v:,.1f}"
        return f"{v:.4g}"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, list) and all(not isinstance(x, dict | list) for x in v):
        return ", ".join(_fmt(x) for x in v) if v else "(none)"
    if v is None:
        return "-"
    s = json.dumps(v) if isinstance(v, dict | list) else str(v)
    return s.replace("|", "\\|")


def _is_pctl(d: Any) -> bool:
    return (isinstance(d, dict) and bool(d) and set(d) <= set(PCTL)
            and all(isinstance(x, int | float) or x is None for x in d.values()))


def _pctl(d: dict[str, Any]) -> str:
    keys = [k for k in PCTL if k in d]
    return " / ".join(keys) + ": " + " / ".join(_fmt(d[k]) for k in keys)


def _table(rows: list[dict[str, Any]]) -> str:
    cols = list(dict.fromkeys(k for r in rows for k in r))
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [(_pctl(r[c]) if _is_pctl(r.get(c)) else _fmt(r.get(c))) for c in cols]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def figures(result: dict[str, Any], skip: tuple[str, ...] = ()) -> str:
    """Every figure of a JSON object: scalars and percentiles in one table (nested keys
    dotted), each list of objects as a table of its own."""
    rows: list[tuple[str, str]] = []
    tables: list[tuple[str, list[dict[str, Any]]]] = []

    def walk(prefix: str, obj: Any, depth: int) -> None:
        for k, v in obj.items():
            key = f"{prefix}{k}"
            if k in skip and not prefix:
                continue
            if _is_pctl(v):
                rows.append((key, _pctl(v)))
            elif isinstance(v, dict) and v and depth < 3:
                walk(key + ".", v, depth + 1)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                tables.append((key, v))
            else:
                rows.append((key, _fmt(v)))

    walk("", result, 0)
    out = ["| figure | value |", "|---|---|"]
    out += [f"| `{k}` | {v} |" for k, v in rows]
    for key, rs in tables:
        out += ["", f"`{key}`:", "", _table(rs)]
    return "\n".join(out)


def _command(env: dict[str, Any]) -> str:
    cmd = re.sub(r"^timeout \d+ ", "", env["command"])
    return cmd.replace(".venv/bin/", "")


def header(name: str, env: dict[str, Any]) -> str:
    m = env["machine"]
    load = ", ".join(f"{x:.1f}" for x in m["load_average"])
    after = ", ".join(f"{x:.1f}" for x in m.get("load_average_after", []))
    rows = [
        ("command", f"`{_command(env)}`"),
        ("date", env["date"]),
        ("commit", f"`{env['commit']}`"),
        ("machine", f"{m['cpu']}, {m['cores']} cores, Linux {m['kernel']}, "
                    f"Python {m['python']}"),
        ("load average (1, 5, 15 min): before -> after", f"{load} -> {after}"),
        ("wall time", f"{env['wall_s']} s"),
        ("exit status", str(env.get("exit_status", 0))),
    ]
    out = ["| run | |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows]
    if env.get("note"):
        out += ["", f"!!! note \"About this run\"\n    {env['note']}"]
    return "\n".join(out)


def targets(result: dict[str, Any]) -> str:
    t = result.get("targets")
    if not isinstance(t, dict) or not t:
        return ""
    rows = []
    for k, v in t.items():
        if isinstance(v, dict):
            v = ", ".join(f"{a}: {_fmt(b)}" for a, b in v.items())
        rows.append(f"| `{k}` | {_fmt(v) if not isinstance(v, str) else v} |")
    return "\n".join(["## Targets", "", "| target | result |", "|---|---|", *rows])


# ------------------------------------------------------------------ the comparison ----
def _me(r: dict[str, Any], norm: bool = False) -> str:
    keys = ("Me_norm", "mu_norm", "sigma_norm") if norm else ("Me_mm", "mu_mm", "sigma_mm")
    if norm and r.get("Me_norm") is None:
        return "-"
    return " / ".join(f"{r[k]:.{4 if norm else 3}f}" for k in keys)


def compare_body(res: dict[str, Any]) -> str:
    rows = res["rows"]
    by = {(r["scenario"], r["reference"], r["controller"]): r for r in rows}
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    scen = list(dict.fromkeys(r["scenario"] for r in rows))
    out = ["## Beside the paper's Tables 1-2", ""]
    for ref, title, norm in (
        ("sim-multisine", "Multi-sine 5 sin(5t) + 2 sin(12.5t) mm (paper Table 1), "
         "M_e / mu / sigma in mm:", False),
        ("sim-square", "Square (paper Table 2, \"normalised\"; the paper gives neither the "
         "square's amplitude and period nor its normalisation; ours: +-5 mm, 4 s period, "
         "smoothed edges of 0.4 s, indices divided by the 10 mm step):", True),
    ):
        if not any(k[1] == ref for k in by):
            continue
        out += [title, "", "| controller | paper | "
                + " | ".join(f"ours, {s}" for s in scen) + " |",
                "|---|---|" + "---|" * len(scen)]
        for c in ctrls:
            base = c.removesuffix("-tuned")
            paper = PAPER[ref].get(c)
            name = f"{PAPER_NAMES[c]} (`{c}`)" if c in PAPER_NAMES else f"`{c}`"
            p = " / ".join(f"{x:.4f}" for x in paper) if paper else "-"
            cells = [_me(by[(s, ref, c)], norm) if (s, ref, c) in by else "-" for s in scen]
            if base not in PAPER_NAMES and c not in PAPER_NAMES:
                name = f"`{c}`"
            out.append(f"| {name} | {p} | " + " | ".join(cells) + " |")
        out.append("")
    out += ["## All rows", ""]
    refs = [x for x in REF_ORDER if any(k[1] == x for k in by)]
    for s in scen:
        out += [f"**{s}** (M_e / mu / sigma, mm)", "",
                "| reference | " + " | ".join(ctrls) + " |", "|---" * (len(ctrls) + 1) + "|"]
        for ref in refs:
            cells = [_me(by[(s, ref, c)]) if (s, ref, c) in by else "-" for c in ctrls]
            out.append(f"| {ref} | " + " | ".join(cells) + " |")
        out.append("")
    out.append(f"Simulated {res['simulated_s']:.0f} s in {res['wall_s']:.1f} s wall: "
               f"realtime_factor {res['realtime_factor']:.1f}"
               + (f", per CPU second {res['realtime_factor_cpu']:.1f}"
                  if "realtime_factor_cpu" in res else "") + ".")
    out += ["", "Control activity (`du_mean_V`, mean |u_k - u_(k-1)| in V per period) and "
            "the command's peak (`u_max_V`), per run:", "",
            "| scenario | reference | " + " | ".join(ctrls) + " |",
            "|---|---" + "|---" * len(ctrls) + "|"]
    for s in scen:
        for ref in refs:
            cells = [f"{by[(s, ref, c)]['du_mean_V']:.3f} / {by[(s, ref, c)]['u_max_V']:.2f}"
                     if (s, ref, c) in by else "-" for c in ctrls]
            out.append(f"| {s} | {ref} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def compare_page(env: dict[str, Any]) -> str:
    setup = _fragment("notes", "compare-setup")
    findings = _fragment("notes", "compare-findings")
    parts = [compare_body(env["result"])]
    if setup:
        parts.insert(0, "## What is compared\n\n" + setup)
    if findings:
        parts.append("## What reproduces, and what does not\n\n" + findings)
    parts.append("Every deviation of the code from the paper, with its reason: "
                 "[paper notes](../paper-notes.md).")
    return "\n\n".join(parts)


# ------------------------------------------------------------------ robustness ------
def _pct(x: Any) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def robustness_page(env: dict[str, Any]) -> str:
    res = env["result"]
    out = [f"{res['samples']} plants drawn with seed {res['seed']} from the box "
           f"`{Path(res['box']['file']).name}` (base scenario "
           f"`{res['box'].get('base_scenario', '?')}`), every controller on every reference. "
           f"Simulated {res['simulated_s']:.0f} s in {res['wall_s']:.1f} s wall, "
           f"{res['realtime_factor_per_core']:.0f} x real time per core.", "",
           "## Per controller and reference", "",
           "| reference | controller | M_e median / p95 / max (mm) | mu p95 (mm) | diverged "
           "| rings |", "|---|---|---|---|---|---|"]
    order = {r: i for i, r in enumerate(REF_ORDER)}
    rows = sorted(res["summary"], key=lambda r: (order.get(r["reference"], 99),
                                                  res["controllers"].index(r["controller"])))
    for r in rows:
        me = r["Me_mm"]
        out.append(f"| {r['reference']} | {r['controller']} | {me['median']:.2f} / "
                   f"{me['p95']:.2f} / {me['max']:.2f} | {r['mu_mm']['p95']:.2f} | "
                   f"{_pct(r.get('diverged_frac'))} | {_pct(r.get('ringing_frac'))} |")
    out += ["", "## Targets", "", "| target | reference | met | figures |", "|---|---|---|---|"]
    for t in res.get("targets", []):
        figs = ", ".join(f"{k} {_fmt(v)}" for k, v in t.items()
                         if k not in ("target", "reference", "met"))
        out.append(f"| {t['target']} | {t.get('reference', '')} | {_fmt(t.get('met'))} | "
                   f"{figs} |")
    out += ["", "Detectors: " + ", ".join(f"`{k}` = {_fmt(v)}"
                                           for k, v in res.get("detectors", {}).items()) + "."]
    return "\n".join(out)


# ------------------------------------------------------------------ commissioned ----
def commissioned_page(env: dict[str, Any]) -> str:
    """ehss_sim.robustness_report's tables of the study's JSON (it owns their layout)."""
    from ehss_sim.robustness_report import commissioned_tables

    res = env["result"]
    b = res["budget"]
    return (f"{res['plants']} plants drawn with seed {res['seed']} from "
            f"`{Path(res['box']).name}`, law `{res['law']}`, a {res['ident_s']:g} s "
            f"identification each, tuning budget {b['n_init']} + {b['rounds']} x "
            f"{b['batch']}; {res['wall_s']:.0f} s wall. M_e in mm.\n\n"
            + commissioned_tables(res))


# ------------------------------------------------------------------ identification --
def identification_page(env: dict[str, Any]) -> str:
    """bench/identify_box.py's own tables of its JSON (the script owns their layout)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("identify_box",
                                                  ROOT / "bench" / "identify_box.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = env["result"]
    return (f"{len(res['rows'])} plant(s), a {res['duration_s']:g} s experiment each, "
            f"{res['wall_s']:.0f} s in all.\n\n" + _demote(mod.table(res)))


# ------------------------------------------------------------------ the pages ---------
BODIES: dict[str, Callable[[dict[str, Any]], str]] = {"compare": compare_page,
                                                      "robustness": robustness_page,
                                                      "commissioned": commissioned_page,
                                                      "identification": identification_page}


def _run_section(name: str, env: dict[str, Any]) -> list[str]:
    parts = [header(name, env)]
    body = BODIES.get(name)
    if body is not None:
        parts.append(body(env))
    else:
        t = targets(env["result"])
        if t:
            parts.append(t)
        parts += ["## Figures", figures(env["result"], skip=("targets",))]
    return parts


def page(name: str) -> str:
    title, what = PAGES[name]
    stored = runs(name)
    parts = [f"# {title}", what]
    if not stored:
        parts.append("No generated run is stored for this page "
                     f"(`docs/results/data/{name}.json`).")
    elif len(stored) == 1:
        parts += ["## This run", *_run_section(name, stored[0][1])]
    else:
        for variant, env in stored:
            parts += [f"## Run: `{_command(env)}`" if variant else "## Run: the defaults",
                      *(_demote(p) for p in _run_section(name, env))]
    carried = _fragment("carried", name)
    if carried:
        parts += ["## Carried over: earlier, longer runs",
                  "Measured before the results pages were generated, with the command and "
                  "the date each states; kept as they were written, not re-run here.",
                  carried]
    return "\n\n".join(p.strip() for p in parts if p) + "\n"


def index_page() -> str:
    out = ["# Results", "",
           "Each page is generated at build time from the stored output of one command "
           "(`docs/results/data/NAME.json`, written by `tools/docgen/run_bench.py`): the "
           "command, its date, commit and machine, then what it printed. Timing figures "
           "are from a shared, noisy development machine: read the ratios against the "
           "baseline each benchmark measures in the same run, not the absolute times. "
           "To refresh a page, run its command through `tools/docgen/run_bench.py` and "
           "commit the JSON.", "",
           "| page | command | date | commit |", "|---|---|---|---|"]
    for name, (title, _) in PAGES.items():
        stored = runs(name)
        if not stored:
            out.append(f"| [{title}]({name}.md) | - | - | - |")
        for i, (_, env) in enumerate(stored):
            link = f"[{title}]({name}.md)" if i == 0 else ""
            out.append(f"| {link} | `{_command(env)}` | {env['date']} | `{env['commit']}` |")
    out += ["", "Results measured before the pages were generated, for which no page above "
            "has a newer run, are on [Carried over](carried-over.md)."]
    return "\n".join(out) + "\n"


def carried_over_page() -> str:
    return ("# Carried over\n\nMeasured results from before the results pages were "
            "generated, each with the command and the date it states; kept as written, "
            "not re-run. The generated pages hold the current runs.\n\n"
            + _fragment("carried", "carried-over"))


def pages() -> dict[str, str]:
    """results/<file>.md -> Markdown, for the docs build."""
    out = {f"results/{n}.md": page(n) for n in PAGES}
    out["results/index.md"] = index_page()
    out["results/carried-over.md"] = carried_over_page()
    return out
