"""The Cusick drape test's report (``benchmarks/cusick.py``): the published bands beside which each drape coefficient
is printed, the target, and the tables of its records."""

from __future__ import annotations

import math

import numpy as np

AGREEMENT_PP = 3.0  # target: explicit and implicit DC within this many percentage points

# Published drape coefficients (percent) of each preset's fabric family: (low, high, source), or None where no
# source was found. None was: the searches (benchmarks/README.md, "The Cusick drape test") reached only the
# openings of papers that measure DC (Cusick 1968; Hu & Chan 1998; Jeong & Phillips 1998; Sanad et al. 2013;
# Matusiak 2017; Kenkare et al., doi:10.1080/00405000701489222), never their tables: no band has a citation.
BANDS: dict[str, tuple[float, float, str] | None] = {
    "cotton": None,
    "cotton_suiting": None,
    "jersey": None,
    "polyester": None,
    "wool": None,
}
# The bands the issue quotes as "commonly cited", without a source: printed beside the figures, marked uncited.
ISSUE_BANDS = {"cotton": (60.0, 76.0), "cotton_suiting": (60.0, 76.0), "wool": (40.0, 70.0)}


def table(records: list[dict]) -> str:
    """Per preset and specimen: both DCs, their difference against the target, the band, nodes, strain and cost;
    with several specimens a preset, each integrator's mean DC as well."""
    drapes = [r for r in records if "error" not in r and "source" not in r]
    by = {(r["preset"], r.get("seed", 0), r["integrator"]): r for r in drapes}
    lines = [
        "| preset | specimen | DC explicit % | DC implicit % | difference pp | published band % | nodes (expl / impl) "
        "| max stretch (expl / impl) | s per simulated s, first 2 s (expl / impl) | s per simulated s, whole run "
        "(expl / impl) | settled at s (expl / impl) |",
        "|---|---|---:|---:|---:|---|---|---|---|---|---|",
    ]
    for preset, seed in dict.fromkeys((r["preset"], r.get("seed", 0)) for r in drapes):
        e, i = by.get((preset, seed, "verlet")), by.get((preset, seed, "implicit"))

        def get(rec, key, fmt):
            return "-" if rec is None or rec.get(key) is None else format(rec[key], fmt)

        diff = "-"
        if e and i:
            d = abs(e["dc_percent"] - i["dc_percent"])
            diff = f"{d:.1f} ({'met' if d <= AGREEMENT_PP else 'missed'})"
        band, issue = BANDS.get(preset), ISSUE_BANDS.get(preset)
        band_text = f"{band[0]:g}-{band[1]:g} ({band[2]})" if band else "no source found"
        if issue:
            band_text += f"; the issue: {issue[0]:g}-{issue[1]:g}, uncited"

        def settled_at(rec):
            if rec is None:
                return "-"
            return f"{rec['simulated_s']:.2f}" + ("" if rec["settled"] else " (cap, not settled)")

        rec = e or i
        shape = "flat" if not rec.get("imperfection_m") else f"{rec['imperfection_m'] * 1e3:g} mm, seed {seed}"
        if rec.get("gravity_ramp_s"):
            shape += f", gravity over {rec['gravity_ramp_s']:g} s"
        lines.append(
            f"| {preset} | {shape} | {get(e, 'dc_percent', '.1f')} | {get(i, 'dc_percent', '.1f')} | {diff} "
            f"| {band_text} "
            f"| {get(e, 'nodes', 'd')} / {get(i, 'nodes', 'd')} "
            f"| {get(e, 'max_stretch', '.4f')} / {get(i, 'max_stretch', '.4f')} "
            f"| {get(e, 'wall_s_per_sim_s_active', '.2f')} / {get(i, 'wall_s_per_sim_s_active', '.2f')} "
            f"| {get(e, 'wall_s_per_sim_s', '.2f')} / {get(i, 'wall_s_per_sim_s', '.2f')} "
            f"| {settled_at(e)} / {settled_at(i)} |"
        )
    means = mean_table(drapes)
    if means:
        lines += ["", means]
    crosses = [r for r in records if "source" in r and "error" not in r]
    if crosses:
        lines += [
            "",
            "| restarted | from the settled shape of | DC at the start % | DC settled % | nodes | settled at s |",
        ]
        lines.append("|---|---|---:|---:|---:|---|")
        for r in crosses:
            lines.append(
                f"| {r['preset']} {r['integrator']} ({r.get('specimen', 'flat')}) | {r['source']} "
                f"| {r['start_dc_percent']:.1f} "
                f"| {r['dc_percent']:.1f} | {r['nodes']} | {r['simulated_s']:.2f}{'' if r['settled'] else ' (cap)'} |"
            )
    return "\n".join(lines)


def mean_difference(explicit: dict, implicit: dict) -> tuple[float, float, bool]:
    """The difference of two integrators' mean DCs over specimens (``{seed: DC}`` each) and its standard error:
    paired by seed where both have the same specimens (each seed is the same specimen for both), the mean of the
    per-specimen differences and their standard deviation over ``sqrt(n)``; otherwise the two means' difference
    with ``sqrt(s_e^2 / n_e + s_i^2 / n_i)``. ``(difference, standard error, paired)``."""
    if explicit.keys() == implicit.keys():
        d = np.array([implicit[k] - explicit[k] for k in explicit])
        return float(d.mean()), float(d.std(ddof=1) / math.sqrt(len(d))), True
    e, i = np.array(list(explicit.values())), np.array(list(implicit.values()))
    return float(i.mean() - e.mean()), math.sqrt(e.var(ddof=1) / len(e) + i.var(ddof=1) / len(i)), False


def mean_table(drapes: list[dict]) -> str:
    """Per preset with more than one specimen: each integrator's mean DC, the standard deviation over its
    specimens, and the difference of the means (implicit minus explicit) against the target, with its standard
    error (:func:`mean_difference`)."""
    lines = []
    for preset in dict.fromkeys(r["preset"] for r in drapes):
        dc = {
            integrator: {
                r.get("seed", 0): r["dc_percent"]
                for r in drapes
                if r["preset"] == preset and r["integrator"] == integrator
            }
            for integrator in ("verlet", "implicit")
        }
        if min(len(v) for v in dc.values()) < 2:
            continue
        e, i = np.array(list(dc["verlet"].values())), np.array(list(dc["implicit"].values()))
        d, se, paired = mean_difference(dc["verlet"], dc["implicit"])
        lines.append(
            f"| {preset} | {len(e)} / {len(i)} | {e.mean():.1f} +- {e.std(ddof=1):.1f} | {i.mean():.1f} +- "
            f"{i.std(ddof=1):.1f} | {d:+.1f} +- {se:.1f}{' (paired)' if paired else ''} "
            f"({'met' if abs(d) <= AGREEMENT_PP else 'missed'}) |"
        )
    if not lines:
        return ""
    head = [
        "| preset | specimens (expl / impl) | mean DC explicit % +- SD | mean DC implicit % +- SD "
        "| implicit minus explicit, pp +- standard error |",
        "|---|---|---:|---:|---:|",
    ]
    return "\n".join(head + lines)
