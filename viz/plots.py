"""Evaluation plots (like the thesis figure) and a per-run summary picture."""

from __future__ import annotations

import csv
import statistics
from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLORS = {
    "cobra": "#1f77b4",
    "cobra-adaptive": "#2ca02c",
    "orca": "#d62728",
    "orca (async)": "#d62728",
    "orca (sync)": "#e377c2",
    "cobra (sipp)": "#9467bd",
    "cobra (terp-ref)": "#ff7f0e",
    "cobra-adaptive (sipp)": "#8c564b",
}


def read_reference(path: str | Path) -> dict[str, dict[int, dict[str, float]]]:
    """Reference CSV → {alg: {robots: {success_rate, prolong_s, prolong_sd_s, plan_ms}}}."""
    rows: dict[str, dict[int, list[dict[str, str]]]] = defaultdict(lambda: defaultdict(list))
    with open(path, newline="") as f:
        for r in csv.DictReader(f, delimiter=";"):
            rows[r["alg"].lower()][int(r["nagents"])].append(r)
    out: dict[str, dict[int, dict[str, float]]] = {}
    for alg, by_n in rows.items():
        out[alg] = {}
        rk = "T" if alg == "orca" else "R"
        for n, rs in sorted(by_n.items()):
            out[alg][n] = {
                "runs": len(rs),
                "success_rate": sum(r["status"] == "SUCCESS" for r in rs) / len(rs),
                "prolong_s": statistics.fmean(float(r["avgProlongT"]) for r in rs) / 1000,
                "prolong_sd_s": statistics.fmean(float(r["varProlongT"]) for r in rs) / 1000,
                # at rest (avgProlongR); the study's own R script uses T for ORCA
                "rest_s": statistics.fmean(float(r[f"avgProlong{rk}"]) for r in rs) / 1000,
                "rest_sd_s": statistics.fmean(float(r[f"varProlong{rk}"]) for r in rs) / 1000,
                "plan_ms": statistics.fmean(float(r["avgPlan"]) for r in rs),
                "wait_ms": statistics.fmean(float(r["avgWait"]) for r in rs),
            }
    return out


def plot_evaluation(
    groups: list[dict[str, Any]],
    out: str | Path,
    reference: str | Path | None = None,
    title: str = "",
) -> Path:
    """Success rate, first-touch and at-rest prolongation (± sd), planning time vs robots."""
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.2), dpi=110)
    by: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for g in groups:
        pl = g.get("planner", "terp")
        by[g["method"] if pl in ("terp", "-") else f"{g['method']} ({pl})"].append(g)
    ref = read_reference(reference) if reference else {}
    ref = {alg: v for alg, v in ref.items() if any(g["method"] == alg for g in groups)}
    for method, gs in sorted(by.items()):
        gs = sorted(gs, key=lambda g: g["robots"])
        n = [g["robots"] for g in gs]
        c = COLORS.get(method, None)
        axes[0].plot(n, [100 * g["success_rate"] for g in gs], "o-", color=c, label=method)
        for ax, key in ((axes[1], "touch"), (axes[2], "travel")):
            # summaries from before first touch was measured have no such value: not 0
            have = [g for g in gs if g.get(f"mean_{key}_prolongation_s") is not None]
            pro = [g[f"mean_{key}_prolongation_s"] for g in have]
            sd = [g.get(f"sd_{key}_prolongation_s") or 0.0 for g in have]
            nk = [g["robots"] for g in have]
            ax.errorbar(nk, pro, yerr=sd, fmt="o-", color=c, capsize=3, label=method)
        if method != "orca":
            axes[3].plot(n, [g["mean_plan_ms"] or 0.0 for g in gs], "o-", color=c, label=method)
    for alg, by_n in sorted(ref.items()):
        n = sorted(by_n)
        c = COLORS.get(alg, None)
        lab = f"{alg} (reference 2015)"
        axes[0].plot(
            n, [100 * by_n[k]["success_rate"] for k in n], "s--", color=c, alpha=0.5, label=lab
        )
        for ax, key in ((axes[1], "prolong"), (axes[2], "rest")):
            ax.errorbar(
                n,
                [by_n[k][f"{key}_s"] for k in n],
                yerr=[by_n[k][f"{key}_sd_s"] for k in n],
                fmt="s--",
                color=c,
                alpha=0.45,
                capsize=3,
                label=lab,
            )
        if alg != "orca":
            axes[3].plot(n, [by_n[k]["plan_ms"] for k in n], "s--", color=c, alpha=0.5, label=lab)
    means = [g["mean_travel_prolongation_s"] for g in groups if g["mean_travel_prolongation_s"]]
    means += [v["rest_s"] for by_n in ref.values() for v in by_n.values()]
    if means:
        for ax in axes[1:3]:
            ax.set_ylim(min(0.0, min(means) - 1.0), max(means) * 1.5 + 1.0)
    axes[0].set(xlabel="robots", ylabel="success rate [%]", ylim=(-5, 105))
    axes[1].set(xlabel="robots", ylabel="prolongation to first touch [s] (ref: avgProlongT)")
    axes[2].set(xlabel="robots", ylabel="prolongation to rest at goal [s] (ref: avgProlongR)")
    axes[3].set(xlabel="robots", ylabel="planning time per task [ms]")
    axes[3].set_yscale("log")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_run_summary(tasks: list[dict[str, Any]], out: str | Path, title: str = "") -> Path:
    """Per-task prolongation histogram and token wait over time, for one run or a sweep."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), dpi=110)
    travel = [
        float(t["travel_prolongation"]) for t in tasks if t.get("travel_prolongation") is not None
    ]
    total = [
        float(t["total_prolongation"]) for t in tasks if t.get("total_prolongation") is not None
    ]
    bins = 30
    axes[0].hist(total, bins=bins, alpha=0.6, label="total (issue → arrival)")
    axes[0].hist(travel, bins=bins, alpha=0.6, label="travel (departure → arrival)")
    axes[0].set(xlabel="prolongation over t0 [s]", ylabel="tasks")
    axes[0].legend(fontsize=8)
    waits = sorted(
        (float(t["issued"]), float(t["token_wait"]) * 1000)
        for t in tasks
        if t.get("token_wait") is not None and t.get("issued") is not None
    )
    if waits:
        axes[1].plot([w[0] for w in waits], [w[1] for w in waits], ".", ms=3)
    axes[1].set(xlabel="task issued at [s]", ylabel="token wait [ms]")
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path)
    plt.close(fig)
    return path
