"""What a campaign found: ``campaign.json`` and ``campaign.png``.

Per controller: the pass rate with its 95 % Wilson score interval (scipy's ``binomtest``),
the same per criterion, percentiles of every metric over the flights that flew, the worst
flights by each criterion and the flights that raised. Per pair of controllers, since they
flew the same flights: how many flights each passes where the other fails, and the exact
McNemar test of those discordant pairs (a two-sided binomial test at one half).
"""

from __future__ import annotations

import math
from itertools import combinations
from pathlib import Path

import numpy as np

PERCENTILES = (1, 5, 25, 50, 75, 95, 99)
CONFIDENCE = 0.95


def pass_rate(passed: int, n: int) -> dict:
    from scipy.stats import binomtest  # here: it takes a second to import

    if n == 0:
        return {"passed": 0, "flights": 0, "rate": None, "ci95": None}
    ci = binomtest(passed, n).proportion_ci(confidence_level=CONFIDENCE, method="wilson")
    return {"passed": passed, "flights": n, "rate": passed / n, "ci95": [ci.low, ci.high]}


def percentiles(values: list) -> dict | None:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return None
    out = {f"p{p}": float(x) for p, x in zip(PERCENTILES, np.percentile(v, PERCENTILES),
                                             strict=True)}
    return {"min": float(v.min()), **out, "max": float(v.max()), "mean": float(v.mean()),
            "n": int(len(v))}


def worst(rows: list[dict], criterion, k: int, paths) -> list[dict]:
    """The k flights furthest on the wrong side of ``criterion`` (passing or not)."""
    flown = [r for r in rows if r["error"] is None and r[criterion.metric] is not None
             and not math.isnan(r[criterion.metric])]
    flown.sort(key=lambda r: (-criterion.badness(r[criterion.metric]), r["flight"]))
    return [{"flight": r["flight"], "seed": r["seed"], criterion.metric: r[criterion.metric],
             "passed": r[criterion.column], "values": {p: r[p] for p in paths}}
            for r in flown[:k]]


def build(rows: list[dict], plan, worst_k: int = 5) -> dict:
    c = plan.campaign
    paths = [d.path for d in c.dispersions]
    by = {k: [r for r in rows if r["controller"] == k] for k in c.controllers}
    out: dict = {"scenario": c.scenario, "flights": c.flights, "seed": c.seed,
                 "until": c.until, "criteria": [k.text for k in c.criteria],
                 "dispersions": {d.path: {d.kind: list(d.params)} for d in c.dispersions},
                 "controllers": {}}
    for name, rs in by.items():
        out["controllers"][name] = {
            **pass_rate(sum(r["passed"] for r in rs), len(rs)),
            "errors": [{"flight": r["flight"], "error": r["error"]} for r in rs if r["error"]],
            "criteria": {k.text: pass_rate(sum(r[k.column] for r in rs), len(rs))
                         for k in c.criteria},
            "metrics": {m: percentiles([r[m] for r in rs]) for m in plan.metrics},
            "worst": {k.text: worst(rs, k, worst_k, paths) for k in c.criteria},
        }
    out["paired"] = paired(by, c.controllers)
    return out


def paired(by: dict[str, list[dict]], controllers) -> list[dict]:
    """Each pair of controllers over the flights both flew."""
    from scipy.stats import binomtest

    out = []
    for a, b in combinations(controllers, 2):
        pa_ = {r["flight"]: r["passed"] for r in by[a]}
        pb = {r["flight"]: r["passed"] for r in by[b]}
        both = sorted(set(pa_) & set(pb))
        only_a = sum(pa_[f] and not pb[f] for f in both)
        only_b = sum(pb[f] and not pa_[f] for f in both)
        n = only_a + only_b
        out.append({"a": a, "b": b, "flights": len(both),
                    "both_pass": sum(pa_[f] and pb[f] for f in both),
                    "only_a_passes": only_a, "only_b_passes": only_b,
                    "neither": sum(not pa_[f] and not pb[f] for f in both),
                    "mcnemar_p": binomtest(only_a, n, 0.5).pvalue if n else 1.0})
    return out


def table(rep: dict) -> str:
    """The report in a few lines for the terminal."""
    lines = []
    for name, r in rep["controllers"].items():
        if r["rate"] is None:
            lines.append(f"{name}: no flights")
            continue
        lo, hi = r["ci95"]
        lines.append(f"{name}: {r['passed']}/{r['flights']} pass, {100 * r['rate']:.1f} % "
                     f"(95 % CI {100 * lo:.1f}-{100 * hi:.1f} %), {len(r['errors'])} raised")
        for text, cr in r["criteria"].items():
            lo, hi = cr["ci95"]
            lines.append(f"  {text:40s} {100 * cr['rate']:5.1f} % ({100 * lo:.1f}-"
                         f"{100 * hi:.1f} %)")
    for p in rep["paired"]:
        lines.append(f"{p['a']} vs {p['b']}: only the first passes {p['only_a_passes']}, "
                     f"only the second {p['only_b_passes']} of {p['flights']} flights "
                     f"(McNemar p = {p['mcnemar_p']:.3g})")
    return "\n".join(lines)


def plot(rows: list[dict], plan, rep: dict, png: Path) -> None:
    """One panel per criterion (its metric's distribution per controller, the limit
    dashed), the pass rates with their intervals, and with ``until = "landing"`` where the
    flights came down."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = plan.campaign
    landing = c.until == "landing" and "final_downrange_m" in plan.metrics
    n = len(c.criteria) + 1 + landing
    cols = n if n <= 3 else 2
    nrows = math.ceil(n / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.6 * cols, 3.4 * nrows), squeeze=False)
    axes = list(axes.flat)
    colours = {k: f"C{j}" for j, k in enumerate(c.controllers)}
    for ax, k in zip(axes, c.criteria, strict=False):
        _histograms(ax, rows, c.controllers, k.metric, colours)
        ax.axvline(k.limit, color="k", ls="--", lw=1)
        ax.set_title(k.text, fontsize=10)
    ax = axes[len(c.criteria)]
    names = list(c.controllers)
    for j, name in enumerate(names):
        r = rep["controllers"][name]
        if r["rate"] is None:
            continue
        lo, hi = r["ci95"]
        x = 100 * r["rate"]
        ax.errorbar([x], [j], xerr=[[x - 100 * lo], [100 * hi - x]], fmt="o",
                    color=colours[name], capsize=4)
        left = x < 50
        ax.annotate(f"{name}\n{x:.1f} % ({100 * lo:.1f}-{100 * hi:.1f})", (x, j),
                    xytext=(0, 8), textcoords="offset points", va="bottom",
                    ha="left" if left else "right", fontsize=8, color=colours[name])
    ax.set_yticks([])
    ax.set_ylim(-0.5, len(names) - 0.5)
    ax.set_xlim(-3, 103)
    ax.set_xlabel("flights passing every criterion [%]")
    ax.set_title("pass rate, 95 % interval", fontsize=10)
    ax.grid(True, axis="x", alpha=0.3)
    if landing:
        ax = axes[len(c.criteria) + 1]
        _histograms(ax, rows, c.controllers, "final_downrange_m", colours)
        ax.set_xlabel("downrange at landing [m]")
        ax.set_title("where the flights came down", fontsize=10)
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle(f"{Path(str(c.scenario)).stem}: {len(rows) // max(1, len(names))} "
                 f"dispersed flights per controller", fontsize=11)
    fig.tight_layout()
    fig.savefig(png, dpi=80)
    plt.close(fig)


def _histograms(ax, rows, controllers, metric: str, colours) -> None:
    values = {k: [r[metric] for r in rows if r["controller"] == k and r[metric] is not None
                  and math.isfinite(r[metric])] for k in controllers}
    every = [x for v in values.values() for x in v]
    if not every:
        ax.text(0.5, 0.5, "no flight flew", ha="center", transform=ax.transAxes)
        return
    bins = np.histogram_bin_edges(every, bins=min(40, max(5, len(every) // 10)))
    for k, v in values.items():
        ax.hist(v, bins=bins, histtype="step", lw=1.4, color=colours[k], label=k)
    ax.set_xlabel(metric)
    ax.set_ylabel("flights")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
