"""Paper-style figures: success vs delay (and vs execution horizon over the full grid), jerk traces with
delayed intervals and chunk switches, episode filmstrips, env-steps/s against batch size, and a scheme's
average across runs."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from acnet_jax import atomic_file  # noqa: E402

STYLE = {"sync": ("k", ":"), "naive": ("tab:red", "-"), "rtc": ("tab:blue", "-"), "rtc_hard": ("tab:cyan", "--"),
         "bid": ("tab:purple", "-"), "training_rtc": ("tab:orange", "-"), "acnet": ("tab:green", "-"),
         "acnet_rtc": ("tab:olive", "--"), "naive_base24": ("tab:brown", "--")}
LABEL = {"sync": "Sync", "naive": "Naive Async", "rtc": "RTC", "rtc_hard": "RTC (hard mask)", "bid": "BID",
         "training_rtc": "Training-RTC", "acnet": "ACNet", "acnet_rtc": "ACNet + RTC",
         "naive_base24": "Naive (base24)"}


def success_vs_delay(rows: list[dict], path, title: str, style: dict | None = None) -> None:
    """One line per scheme (style: {scheme: (colour, linestyle)}, default STYLE)."""
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for scheme in dict.fromkeys(r["scheme"] for r in rows):
        rs = sorted((r for r in rows if r["scheme"] == scheme), key=lambda r: r["d"])
        d = np.array([r["d"] for r in rs])
        s = np.array([r["success"] for r in rs])
        se = np.array([r["success_se"] for r in rs])
        c, ls = (style or STYLE).get(scheme, ("gray", "-"))
        ax.errorbar(d, s, yerr=se, color=c, ls=ls, marker="o", ms=4, capsize=2, label=LABEL.get(scheme, scheme))
    _finish(fig, ax, "inference delay d (control steps)", "success rate", title, 8, path)


def success_vs_horizon(rows: list[dict], path, title: str, style: dict | None = None) -> bool:
    """The full (d, e) grid: one panel per d with more than one e, success vs e, one line per scheme.

    rows: {"scheme", "d", "e", "success", "success_se"}. Returns False (and writes nothing) when no d has
    two e's for an async scheme, i.e. the sweep ran the headline cells only."""
    # sync's rows repeat its d = 0 cells over every d, so only the async schemes' e's decide what the grid holds
    asy = [r for r in rows if r["scheme"] != "sync"]
    ds = sorted(d for d in {r["d"] for r in asy} if len({r["e"] for r in asy if r["d"] == d}) > 1)
    if not ds:
        return False
    fig, axes = plt.subplots(1, len(ds), figsize=(2.9 * len(ds) + 0.6, 3.4), sharey=True, squeeze=False)
    for ax, d in zip(axes[0], ds):
        for scheme in dict.fromkeys(r["scheme"] for r in rows):
            rs = sorted((r for r in rows if r["scheme"] == scheme and r["d"] == d), key=lambda r: r["e"])
            if not rs:
                continue
            c, ls = (style or STYLE).get(scheme, ("gray", "-"))
            ax.errorbar([r["e"] for r in rs], [r["success"] for r in rs], yerr=[r["success_se"] for r in rs],
                        color=c, ls=ls, marker="o", ms=3, capsize=2, label=LABEL.get(scheme, scheme))
        ax.set_title(f"d = {d}", fontsize=9)
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.set_xlabel("execution horizon e")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    return True


def jerk_traces(traces: dict, e: int, d: int, path, title: str, steps: int = 50) -> None:
    """traces: scheme -> (jerk (T-2,), valid (T,)). Gray: delayed intervals; dashed: chunk switches."""
    fig, ax = plt.subplots(figsize=(7, 3.2))
    n = steps
    for c in range(0, n, e):
        if d > 0:
            ax.axvspan(c, min(c + d, n), color="0.88", lw=0)
        if 0 < c + d < n:
            ax.axvline(c + d, color="0.4", ls="--", lw=0.7)
    for scheme, (jerk, valid) in traces.items():
        j = np.asarray(jerk)[:n].astype(float)
        j[~np.asarray(valid)[2:2 + len(j)]] = np.nan
        col, ls = STYLE.get(scheme, ("gray", "-"))
        ax.plot(np.arange(len(j)), j, color=col, ls=ls, lw=1.3, label=LABEL.get(scheme, scheme))
    ax.set_xlim(0, n)
    ax.set_xlabel("executed step")
    ax.set_ylabel("jerk $J_t$")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    _save(fig, path)


def throughput(env_only: dict[int, float], schemes: dict[str, tuple[int, float]], path, title: str) -> None:
    """Env-steps/s against envs stepped at once (log x): env_only {envs: rate} as a line, and each scheme of the
    sweep with its policy in the loop, {scheme: (envs, rate)}, as one point."""
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    if env_only:
        n = sorted(env_only)
        ax.plot(n, [env_only[k] for k in n], color="0.3", marker="s", ms=4, label="env only (random commands)")
    for scheme, (n, r) in schemes.items():
        ax.plot([n], [r], color=STYLE.get(scheme, ("gray", "-"))[0], marker="o", ls="none",
                label=f"{LABEL.get(scheme, scheme)} (policy in the loop)")
    ax.set_xscale("log", base=2)
    ax.set_ylim(0, 1.1 * max([*env_only.values(), *(r for _, r in schemes.values())], default=1.0))
    _finish(fig, ax, "envs stepped at once (all levels)", "env-steps/s", title, 7, path)


def across_runs(rows: list[dict], names: list[str], path, title: str, ylabel: str,
                ref: dict[str, float] | None = None, ref_label: str = "paper", zero: bool = False) -> None:
    """Rows of a spread table (experiments/compare_reruns.spread, one per scheme): each run's value as a dot
    (a colour per run), their mean with +-1 SD across the runs as a black bar, and ref {scheme: value} as a
    star, so the gap between runs and to the reference is seen at once; zero draws the y = 0 line (gains)."""
    fig, ax = plt.subplots(figsize=(1.0 * len(rows) + 2.5, 3.8))
    labelled = set()

    def label(what):  # each legend entry once
        if what in labelled:
            return None
        labelled.add(what)
        return what

    for x, r in enumerate(rows):
        for i, v in enumerate(r["runs"]):
            if v is not None:
                dx = 0.5 * (i / max(1, len(names) - 1) - 0.5)
                ax.plot(x + dx, v, "o", ms=5, color=f"C{i}", label=label(names[i]))
        ax.errorbar(x, r["mean"], yerr=r["sd"], color="k", marker="_", ms=18, capsize=4, lw=1.5,
                    label=label("mean +- SD across runs"))
        if ref and r["scheme"] in ref:
            ax.plot(x, ref[r["scheme"]], "*", ms=11, color="tab:red", label=label(ref_label))
    ax.set_xticks(range(len(rows)), [LABEL.get(r["scheme"], r["scheme"]) for r in rows], rotation=30, ha="right")
    if zero:
        ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlim(-0.6, len(rows) - 0.4)
    ax.legend(fontsize=7, ncol=2)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    _save(fig, path)


def filmstrip(frames: list, titles: list[str], path, title: str, cols: int = 4) -> None:
    """Pictures of one episode (each (H, W, 3) uint8) in a grid, each under its caption."""
    rows = -(-len(frames) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.4 * cols, 2.5 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, img, t in zip(axes.flat, frames, titles):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(t, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def _finish(fig, ax, xlabel: str, ylabel: str, title: str, legend_size: int, path) -> None:
    """One panel's labels, title, grid and legend, then the save."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=legend_size)
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path) -> None:
    """The figure goes out whole or not at all: a PNG cut off mid-write (a killed run, a full disk) is broken."""
    path = str(path)
    with atomic_file.atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=130, format=path.rsplit(".", 1)[-1])
    plt.close(fig)
