"""PNG plots of the benchmark tables (matplotlib, no display)."""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _finite(value):
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def pareto_front(points):
    """The (time, error) points no other point beats in both, sorted by time."""
    front, best = [], math.inf
    for time_ms, error in sorted(points):
        if error < best:
            front.append((time_ms, error))
            best = error
    return front


def time_against_error(rows, path, error_field, title):
    """Every contender's frame time against its error, with the Pareto front."""
    fig, ax = plt.subplots(figsize=(7, 5))
    methods = sorted({row["method"] for row in rows})
    points = []
    for method in methods:
        xs, ys = [], []
        for row in rows:
            if row["method"] == method and _finite(row.get("frame_ms_median")) and _finite(row.get(error_field)):
                xs.append(float(row["frame_ms_median"]))
                ys.append(100.0 * float(row[error_field]))
        if xs:
            ax.scatter(xs, ys, label=method, s=28)
            points += list(zip(xs, ys))
    front = pareto_front(points)
    if front:
        ax.plot(*zip(*front), "k--", lw=0.8, label="Pareto front")
    ax.set_xscale("log")
    ax.set_xlabel("frame time (ms, median of warm frames; Cycles: one render)")
    ax.set_ylabel(f"{error_field} (%)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure5(rows, path, title):
    """Frames per second against the number of blocks (the paper's Figure 5), with the error."""
    fig, ax = plt.subplots(figsize=(7, 5))
    error_ax = ax.twinx()
    for method, style in (("hierarchical", "o-"), ("flat", "s--")):
        mine = sorted((int(r["blocks"]), r) for r in rows if r["method"] == method)
        if not mine:
            continue
        blocks = [b for b, _ in mine]
        ax.plot(blocks, [1000.0 / float(r["frame_ms_median"]) for _, r in mine], style, label=f"{method} fps")
        errors = [100.0 * float(r["cont_rel_rmse_covered"]) if _finite(r.get("cont_rel_rmse_covered")) else math.nan
                  for _, r in mine]
        error_ax.plot(blocks, errors, style, alpha=0.4, color="tab:red", label=f"{method} error")
    ax.set_xscale("log")
    ax.set_xlabel("blocks M (N / M particles per block)")
    ax.set_ylabel("frames per second")
    error_ax.set_ylabel("relative RMSE vs continuous reference (%)", color="tab:red")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    lines = ax.get_legend_handles_labels()
    more = error_ax.get_legend_handles_labels()
    ax.legend(lines[0] + more[0], lines[1] + more[1], fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def time_against_n(rows, path, title):
    """Frame time against the particle count N, per method."""
    fig, ax = plt.subplots(figsize=(7, 5))
    for method in sorted({row["method"] for row in rows}):
        mine = sorted((int(r["particles"]), float(r["frame_ms_median"])) for r in rows if r["method"] == method)
        if mine:
            ax.plot(*zip(*mine), "o-", label=method)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("particles N")
    ax.set_ylabel("frame time (ms, median)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
