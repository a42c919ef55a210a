"""The figures of a session, as PNG bytes (matplotlib, Agg): for `ttbot sim`'s plot and `ttbot report`.

Each function takes what it draws (no config, no files) and returns the PNG.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

STATE_COLOURS = {
    "waiting": "#9e9e9e",
    "tracking": "#1f77b4",
    "striking": "#d62728",
    "recovery": "#2ca02c",
    "fault": "#000000",
}
CAUSE_COLOURS = {"plan": "#1f77b4", "correction": "#ff7f0e", "servo_correction": "#2ca02c", "recovery": "#9467bd"}


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def landings(
    landings_xyt: Sequence[tuple[float, float, float, float]],
    region_xy: np.ndarray,
    comfort_xy: tuple[float, float],
    table_wl_m: tuple[float, float],
    title: str,
) -> bytes:
    """The paper's Fig. 7: each return's landing point (x, y) and its target (tx, ty) on the
    opponent's half, with the landing region and P_OO; the colour goes with the return's order.
    Beside it, each landing point from its own target [cm], where the spread shows."""
    w, length = table_wl_m
    fig, (ax, near) = plt.subplots(1, 2, figsize=(9, 5.5), gridspec_kw={"width_ratios": [1.1, 1]})
    ax.add_patch(plt.Rectangle((-w / 2, 0), w, length / 2, fill=False, color="k"))
    ax.fill(region_xy[:, 0], region_xy[:, 1], alpha=0.15, label="landing region")
    ax.plot(*comfort_xy, "+", color="k", ms=10, label="P_OO")
    if landings_xyt:
        pts = np.array(landings_xyt)
        n = np.arange(len(pts))
        for x, y, tx, ty in pts:
            ax.plot([tx, x], [ty, y], "-", color="0.7", lw=0.6, zorder=1)
        order = ax.scatter(pts[:, 0], pts[:, 1], c=n, cmap="viridis", s=14, zorder=3, label="landings")
        ax.plot(pts[:, 2], pts[:, 3], "x", color="r", ms=6, zorder=2, label="targets")
        d = 100.0 * (pts[:, :2] - pts[:, 2:])
        near.scatter(d[:, 0], d[:, 1], c=n, cmap="viridis", s=14)
        r = float(np.mean(np.hypot(d[:, 0], d[:, 1])))
        near.add_patch(plt.Circle((0, 0), r, fill=False, ls="--", color="0.4", label=f"mean error {r:.1f} cm"))
        lim = max(float(np.abs(d).max()) * 1.15, 1.0)
        near.set_xlim(-lim, lim)
        near.set_ylim(-lim, lim)
        near.legend(loc="lower right", fontsize=8)
        fig.colorbar(order, ax=near, shrink=0.7, label="return")
    near.plot(0, 0, "x", color="r", ms=8)
    near.set_xlabel("x from the target [cm]")
    near.set_ylabel("y from the target [cm]")
    near.set_aspect("equal")
    near.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title)
    return _png(fig)


def landing_error(errors_m: Sequence[float], window: int = 5) -> bytes:
    """The landing error of each return in order, with its running mean over `window` returns."""
    fig, ax = plt.subplots(figsize=(7, 3))
    e = 100.0 * np.asarray(errors_m, float)
    ax.plot(np.arange(1, e.size + 1), e, ".", ms=5, label="return")
    if e.size >= window:
        mean = np.convolve(e, np.ones(window) / window, mode="valid")
        ax.plot(np.arange(window, e.size + 1), mean, "-", color="r", label=f"mean of the last {window}")
    ax.set_xlabel("return")
    ax.set_ylabel("landing error [cm]")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _png(fig)


def latency(latencies_s: Sequence[float], causes: Sequence[str]) -> bytes:
    """Histogram of frame capture to the arm's new setpoint, one colour per path (cause)."""
    fig, ax = plt.subplots(figsize=(7, 3))
    ms = 1000.0 * np.asarray(latencies_s, float)
    c = np.asarray(causes)
    if ms.size:
        bins = np.linspace(0.0, max(float(np.percentile(ms, 99.5)) * 1.1, 1.0), 40)
        for cause in sorted(set(causes)):
            ax.hist(np.clip(ms[c == cause], 0, bins[-1]), bins=bins, alpha=0.6, label=f"{cause} ({(c == cause).sum()})",
                    color=CAUSE_COLOURS.get(cause))  # fmt: skip
        ax.legend(fontsize=8)
    ax.set_xlabel("frame capture -> arm setpoint [ms]")
    ax.set_ylabel("setpoint changes")
    return _png(fig)


def timeline(transitions: Sequence[tuple[float, str]], t_end: float) -> bytes:
    """The state machine's state over time: one bar per state, from each transition (t [s] since the start)."""
    fig, ax = plt.subplots(figsize=(9, 2.2))
    names = list(STATE_COLOURS)
    ends = [t for t, _ in transitions[1:]] + [t_end] * bool(transitions)
    for (t, state), end in zip(transitions, ends, strict=True):
        row = names.index(state) if state in names else len(names)
        ax.broken_barh([(t, max(end - t, 1e-3))], (row - 0.4, 0.8), color=STATE_COLOURS.get(state, "#8c564b"))
    if not transitions:
        ax.text(0.5, 0.5, "no transition recorded", transform=ax.transAxes, ha="center", va="center")
    ax.set_yticks(range(len(names)), names)
    ax.set_xlim(0, max(t_end, 1e-3))
    ax.set_xlabel("time since the start [s]")
    ax.invert_yaxis()
    return _png(fig)


def outcomes(returned: int, lost: dict[str, int]) -> bytes:
    """Balls returned onto the opponent's half and the others by why they were lost."""
    fig, ax = plt.subplots(figsize=(7, 0.6 + 0.45 * (1 + len(lost))))
    labels = ["returned", *lost]
    values = [returned, *lost.values()]
    ax.barh(labels, values, color=["#2ca02c"] + ["#d62728"] * len(lost))
    for i, v in enumerate(values):
        ax.text(v, i, f" {v}", va="center")
    ax.invert_yaxis()
    ax.set_xlabel("balls")
    return _png(fig)


def cpu(per_process: dict[str, float]) -> bytes:
    """Mean CPU of each process [% of one core]."""
    fig, ax = plt.subplots(figsize=(7, 0.6 + 0.45 * len(per_process)))
    ax.barh(list(per_process), list(per_process.values()), color="#1f77b4")
    for i, v in enumerate(per_process.values()):
        ax.text(v, i, f" {v:.0f} %", va="center")
    ax.invert_yaxis()
    ax.set_xlabel("CPU [% of one core]")
    return _png(fig)


def points_won(table: dict[str, dict[str, dict]]) -> bytes:
    """Competitive play against the simulated player: for each level (one panel) and policy, the
    points won per 100 balls with their 95 % interval, the points lost, and the robot's own miss
    rate (rows of `ttbot experiment --competitive`: {level: {policy: row}})."""
    fig, axes = plt.subplots(1, len(table), figsize=(4.2 * len(table), 4.2), sharey=True, squeeze=False)
    for ax, (level, rows) in zip(axes[0], table.items(), strict=True):
        names = list(rows)
        x = np.arange(len(names))
        won = np.array([r["won_per_100"] for r in rows.values()])
        ci = np.array([r["won_ci_95"] for r in rows.values()])
        lost = np.array([r["lost_per_100"] for r in rows.values()])
        miss = np.array([100.0 * r["robot_miss_rate"] for r in rows.values()])
        ax.bar(x - 0.2, won, 0.4, yerr=[won - ci[:, 0], ci[:, 1] - won], capsize=3, color="#2ca02c", label="won")
        ax.bar(x + 0.2, lost, 0.4, color="#d62728", alpha=0.7, label="lost")
        ax.plot(x, miss, "kD", ms=5, label="robot miss rate [%]")
        ax.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
        ax.set_title(f"player: {level}")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("points per 100 balls (won: 95 % CI)")
    axes[0][0].legend(fontsize=8)
    return _png(fig)


def changes(series: dict[str, tuple[np.ndarray, np.ndarray]], bound_m: float, window: int) -> bytes:
    """The landing error along Y over the returns after each change of `ttbot experiment --changes`
    ({change: (errors [m], trailing mean error [m])}, one panel each): every return, the mean error of
    the last `window`, and its bound."""
    fig, axes = plt.subplots(len(series), 1, figsize=(7, 2.6 * len(series)), sharex=True, squeeze=False)
    for ax, (name, (errors, mean_error)) in zip(axes[:, 0], series.items(), strict=True):
        k = np.arange(1, len(errors) + 1)
        ax.plot(k, 100.0 * errors, ".", ms=3, alpha=0.4, label="return")
        ax.plot(k, 100.0 * mean_error, "-", color="r", label=f"|mean| of the last {window}")
        ax.axhline(100.0 * bound_m, color="k", ls="--", lw=0.8, label=f"{100.0 * bound_m:g} cm")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(name, fontsize=9)
        ax.set_ylabel("landing error Y [cm]")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="upper right")
    axes[-1][0].set_xlabel("returns after the change")
    return _png(fig)


def spreads(summary: dict) -> bytes:
    """The landing spread (std along Y) of each condition of `ttbot experiment`, in both regimes
    when it has the spin-seen one, against the noise floor and the model floor (the summary of
    ExperimentResult.summary()), and each regime's learnable floor when the summary has it."""
    regimes = {"as configured": summary["conditions"], "spin seen": summary.get("spin_seen", {})}
    names = [f"{law}\n{regime}" for regime, rows in regimes.items() for law in rows]
    stds = [100.0 * row["std_y"] for rows in regimes.values() for row in rows.values()]
    fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(names), 3.6))
    ax.bar(np.arange(len(names)), stds, 0.6, color="#1f77b4")
    ax.axhline(100.0 * summary["noise_floor_std_y"], color="k", ls="--", lw=1, label="noise floor (true ball)")
    ax.axhline(100.0 * summary["model_floor_std_y"], color="#d62728", ls=":", lw=1, label="model floor (ball as seen)")
    first = 0
    for key, rows in zip(("conditions", "spin_seen"), regimes.values(), strict=True):
        floor = summary.get("learnable_floor", {}).get(key)
        if floor is not None and rows:  # over its own regime's bars
            label = "learnable floor (best predictor of q)" if first == 0 else None
            span = (first - 0.4, first + len(rows) - 0.6)
            ax.hlines(100.0 * floor["floor_std_y"], *span, color="#2ca02c", lw=2, label=label)
        first += len(rows)
    ax.set_xticks(np.arange(len(names)), names, fontsize=8)
    ax.set_ylabel("landing spread, std Y [cm]")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)
