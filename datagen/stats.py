"""Statistics of a dataset's committed shards, from its Parquet index only (fast at 3.27 M rows).

Per (scene type, expert), per expert and overall: problems, accepted, acceptance %, failure modes
(% of problems with env_collision, self_collision, joint_limit, timeout), the share of problems
whose final pose is within 1 cm / 5 cm / 15° / 30° of the target, time per accepted trajectory
(median and p95 of total_time_s, and all expert time / accepted), EE path length and orientation
travelled (mean ± std over accepted) and smooth % (SPARC of joint and EE speed both < -1.6, the
paper's reading).

Trajectory quality (``quality`` per group, over accepted trajectories; the second table; issue 14):
hand rotation travelled (mean ± std, and % turning the hand more than 270°), rotation beyond the
direct start→end rotation (mean ± std), first-step ratio (first joint step ÷ mean step: median and
% ≥ 5 %; likewise the last step), coefficient of variation of the joint step lengths (median) and
duration [s] (mean ± std). Datasets written before these index columns show "-" (null).
"""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from schemas.index import SCENE_TYPES
from schemas.reader import open_dataset

FAILURE_CODES = ("env_collision", "self_collision", "joint_limit", "timeout")
SMOOTH_SPARC = -1.6
#: A trajectory "spins" the hand when it turns it more than this in total [deg].
SPIN_DEG = 270.0
#: A first (last) step under this share of the mean step stands still at the start (end).
STEP_RATIO_MIN = 0.05
QUALITY_COLUMNS = ["duration_s", "ee_rotation_excess_deg", "first_step_ratio", "last_step_ratio", "joint_step_cv"]
STATS_COLUMNS = ["scene_type", "expert", "accepted", "error_codes", "total_time_s", "ee_path_length_m",
                 "ee_rotation_deg", "sparc_joint", "sparc_ee", "final_position_error_m",
                 "final_rotation_error_deg", *QUALITY_COLUMNS, "min_clearance_m"]


def _f(x) -> float | None:
    x = float(x)
    return None if not math.isfinite(x) else x


def _code_masks(col: pa.ChunkedArray, n: int) -> dict[str, np.ndarray]:
    col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    flat = pc.list_flatten(col).to_numpy(zero_copy_only=False)
    parents = pc.list_parent_indices(col).to_numpy()
    out = {}
    for code in FAILURE_CODES:
        m = np.zeros(n, dtype=bool)
        m[parents[flat == code]] = True
        out[code] = m
    return out


def _group(mask: np.ndarray, cols: dict[str, np.ndarray], codes: dict[str, np.ndarray]) -> dict:
    n = int(mask.sum())
    acc = mask & cols["accepted"]
    na = int(acc.sum())
    pct = (lambda m: _f(100.0 * m.sum() / n) if n else None)
    pos, rot = cols["final_position_error_m"], cols["final_rotation_error_deg"]
    times = cols["total_time_s"][acc]
    times = times[np.isfinite(times)]
    all_time = cols["total_time_s"][mask]
    out = {
        "problems": n, "accepted": na, "acceptance_pct": pct(acc),
        "failures_pct": {code: pct(mask & codes[code]) for code in FAILURE_CODES},
        "within_pct": {
            "1cm": pct(mask & (pos < 0.01)), "5cm": pct(mask & (pos < 0.05)),
            "15deg": pct(mask & (rot < 15.0)), "30deg": pct(mask & (rot < 30.0)),
        },
        "time_per_accepted_s": {
            "median": _f(np.median(times)) if len(times) else None,
            "p95": _f(np.percentile(times, 95)) if len(times) else None,
            "all_expert_time_per_accepted": _f(np.nansum(all_time) / na) if na else None,
        },
    }
    for key, col in (("ee_path_length_m", "ee_path_length_m"), ("ee_rotation_deg", "ee_rotation_deg")):
        v = cols[col][acc]
        v = v[np.isfinite(v)]
        out[key] = {"mean": _f(v.mean()) if len(v) else None, "std": _f(v.std()) if len(v) else None}
    smooth = acc & (cols["sparc_joint"] < SMOOTH_SPARC) & (cols["sparc_ee"] < SMOOTH_SPARC)
    out["smooth_pct"] = _f(100.0 * smooth.sum() / na) if na else None
    out["quality"] = quality(acc, cols)
    return out


def _finite(cols: dict[str, np.ndarray], name: str, mask: np.ndarray) -> np.ndarray:
    v = cols[name][mask]
    return v[np.isfinite(v)]


def quality(mask: np.ndarray, cols: dict[str, np.ndarray]) -> dict:
    """Trajectory-quality summary of the rows in `mask` (accepted ones; see the module docstring).

    Every statistic is over the rows whose value is recorded (finite); None when there is none.
    """
    def mean_std(name):
        v = _finite(cols, name, mask)
        return {"mean": _f(v.mean()) if len(v) else None, "std": _f(v.std()) if len(v) else None, "n": int(len(v))}

    def ratio(name):
        v = _finite(cols, name, mask)
        return {"median": _f(np.median(v)) if len(v) else None,
                "pct_ge_5": _f(100.0 * np.mean(v >= STEP_RATIO_MIN)) if len(v) else None, "n": int(len(v))}

    rot = _finite(cols, "ee_rotation_deg", mask)
    cv = _finite(cols, "joint_step_cv", mask)
    return {
        "rotation_deg": {**mean_std("ee_rotation_deg"),
                         "pct_over_270": _f(100.0 * np.mean(rot > SPIN_DEG)) if len(rot) else None},
        "rotation_beyond_direct_deg": mean_std("ee_rotation_excess_deg"),
        "first_step_ratio": ratio("first_step_ratio"),
        "last_step_ratio": ratio("last_step_ratio"),
        "joint_step_cv": {"median": _f(np.median(cv)) if len(cv) else None, "n": int(len(cv))},
        "duration_s": mean_std("duration_s"),
    }


def compute_stats(table: pa.Table) -> dict:
    """Statistics of an index table (schemas.index columns). Returns plain JSON values."""
    n = table.num_rows
    cols: dict[str, np.ndarray] = {}
    for c in ("total_time_s", "ee_path_length_m", "ee_rotation_deg", "sparc_joint", "sparc_ee",
              "final_position_error_m", "final_rotation_error_deg", *QUALITY_COLUMNS):
        if c in table.column_names:  # null (an older dataset) reads as NaN
            cols[c] = np.asarray(table[c].to_numpy(zero_copy_only=False), dtype=np.float64)
        else:
            cols[c] = np.full(n, np.nan)
    cols["accepted"] = np.asarray(table["accepted"].to_numpy(zero_copy_only=False), dtype=bool)
    codes = _code_masks(table["error_codes"], n)
    stype = table["scene_type"].combine_chunks().dictionary_encode()
    expert = table["expert"].combine_chunks().dictionary_encode()
    st_names, st_idx = stype.dictionary.to_pylist(), stype.indices.to_numpy(zero_copy_only=False)
    ex_names, ex_idx = expert.dictionary.to_pylist(), expert.indices.to_numpy(zero_copy_only=False)
    order = [s for s in SCENE_TYPES if s in st_names] + sorted(s for s in st_names if s not in SCENE_TYPES)
    groups = []
    everything = np.ones(n, dtype=bool)
    for e in sorted(ex_names):
        em = ex_idx == ex_names.index(e)
        for s in order:
            m = em & (st_idx == st_names.index(s))
            if m.any():
                groups.append({"scene_type": s, "expert": e, **_group(m, cols, codes)})
        groups.append({"scene_type": "all", "expert": e, **_group(em, cols, codes)})
    groups.append({"scene_type": "all", "expert": "all", **_group(everything, cols, codes)})
    return {"problems": n, "accepted": int(cols["accepted"].sum()), "groups": groups,
            "clearance": clearance_stats(table)}


# ---- minimum clearance (index column min_clearance_m; null in datasets written before it) --------
CLEARANCE_THRESHOLDS_M = (0.005, 0.01)


def _clearances(table: pa.Table) -> np.ndarray:
    """min_clearance_m [m] of the accepted rows that have one (finite)."""
    if "min_clearance_m" not in table.column_names:
        return np.zeros(0)
    acc = np.asarray(table["accepted"].to_numpy(zero_copy_only=False), dtype=bool)
    v = np.asarray(pc.fill_null(table["min_clearance_m"], float("nan")).to_numpy(zero_copy_only=False), dtype=np.float64)
    v = v[acc]
    return v[np.isfinite(v)]


def clearance_stats(table: pa.Table) -> dict:
    """Minimum clearance of the accepted trajectories: count with a value, min, p5, median [m], and
    the share (%) under each of CLEARANCE_THRESHOLDS_M."""
    v = _clearances(table)
    out = {"count": int(len(v)), "min_m": None, "p5_m": None, "median_m": None}
    if len(v):
        out.update(min_m=_f(v.min()), p5_m=_f(np.percentile(v, 5)), median_m=_f(np.median(v)))
    out["under_pct"] = {f"{1000 * t:g}mm": (_f(100.0 * (v < t).mean()) if len(v) else None)
                        for t in CLEARANCE_THRESHOLDS_M}
    return out


def format_clearance(c: dict) -> str:
    """One line: the minimum clearance of accepted trajectories (or that the dataset has none)."""
    if not c or not c.get("count"):
        return "min clearance: - (no accepted trajectory with min_clearance_m; written before the column?)"
    mm = lambda v: _fmt(None if v is None else 1000 * v, 1)  # noqa: E731
    under = ", ".join(f"< {k}: {_fmt(v)}%" for k, v in c["under_pct"].items())
    return (f"min clearance of {c['count']} accepted: min {mm(c['min_m'])} mm, p5 {mm(c['p5_m'])} mm, "
            f"median {mm(c['median_m'])} mm; {under}")


def plot_clearance(table: pa.Table, out_png: str) -> bool:
    """Histogram of min_clearance_m [mm] of the accepted trajectories by expert; False when none."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not len(_clearances(table)):
        return False
    fig, ax = plt.subplots(figsize=(7, 4))
    experts = table["expert"].to_pylist()
    for e in sorted(set(experts)):
        v = _clearances(table.filter(pc.equal(table["expert"], e)))
        if len(v):
            ax.hist(1000 * np.minimum(v, 0.1), bins=40, histtype="step", linewidth=1.5, label=f"{e} (n={len(v)})")
    for t in CLEARANCE_THRESHOLDS_M:
        ax.axvline(1000 * t, color="grey", linestyle=":", linewidth=1)
    ax.set(title="minimum mesh clearance of accepted trajectories (capped at 100 mm)", xlabel="mm", ylabel="count")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return True


def dataset_stats(path: str, storage_options: dict | None = None) -> dict:
    """compute_stats over the committed shards of the dataset at `path` (fsspec `storage_options`
    for a URL), plus manifest counts."""
    ds = open_dataset(path, storage_options)
    table = ds.read_index(columns=STATS_COLUMNS)
    out = compute_stats(table)
    out["dataset"] = str(path)
    out["schema_version"] = ds.schema_version
    out["manifest"] = ds.manifest.counts()
    out["splits"] = {s: sum(e.num_trajectories for e in ds.shards(s)) for s in ("train", "val", "test")}
    return out


def _fmt(v, digits=1) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _render(head: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.rjust(wd) if i > 1 else h.ljust(wd) for i, (h, wd) in enumerate(zip(head, widths)))]
    lines.append("  ".join("-" * wd for wd in widths))
    for r in rows:
        lines.append("  ".join(c.rjust(wd) if i > 1 else c.ljust(wd) for i, (c, wd) in enumerate(zip(r, widths))))
    return "\n".join(lines)


def _pm(d: dict, digits: int) -> str:
    return "-" if d["mean"] is None else f"{_fmt(d['mean'], digits)}±{_fmt(d['std'], digits)}"


def format_quality_table(stats: dict) -> str:
    """The trajectory-quality table (accepted trajectories) of compute_stats' groups."""
    head = ["scene_type", "expert", "accepted", "rot deg", ">270°%", "beyond deg", "1st med", "1st≥5%",
            "last med", "last≥5%", "step cv", "dur s"]
    rows = []
    for g in stats["groups"]:
        q = g["quality"]
        rows.append([
            g["scene_type"], g["expert"], str(g["accepted"]), _pm(q["rotation_deg"], 0),
            _fmt(q["rotation_deg"]["pct_over_270"]), _pm(q["rotation_beyond_direct_deg"], 0),
            _fmt(q["first_step_ratio"]["median"], 3), _fmt(q["first_step_ratio"]["pct_ge_5"]),
            _fmt(q["last_step_ratio"]["median"], 3), _fmt(q["last_step_ratio"]["pct_ge_5"]),
            _fmt(q["joint_step_cv"]["median"], 2), _pm(q["duration_s"], 2),
        ])
    return _render(head, rows)


def format_table(stats: dict) -> str:
    """A fixed-width text table of compute_stats' groups."""
    head = ["scene_type", "expert", "problems", "accepted", "acc%", "env%", "self%", "limit%", "tmout%",
            "<1cm%", "<5cm%", "<15°%", "<30°%", "t_med s", "t_p95 s", "s/acc", "path m", "rot deg", "smooth%"]
    rows = []
    for g in stats["groups"]:
        f, w, t = g["failures_pct"], g["within_pct"], g["time_per_accepted_s"]
        rows.append([
            g["scene_type"], g["expert"], str(g["problems"]), str(g["accepted"]), _fmt(g["acceptance_pct"]),
            _fmt(f["env_collision"]), _fmt(f["self_collision"]), _fmt(f["joint_limit"]), _fmt(f["timeout"]),
            _fmt(w["1cm"]), _fmt(w["5cm"]), _fmt(w["15deg"]), _fmt(w["30deg"]),
            _fmt(t["median"], 2), _fmt(t["p95"], 2), _fmt(t["all_expert_time_per_accepted"], 2),
            f"{_fmt(g['ee_path_length_m']['mean'], 2)}±{_fmt(g['ee_path_length_m']['std'], 2)}",
            f"{_fmt(g['ee_rotation_deg']['mean'], 0)}±{_fmt(g['ee_rotation_deg']['std'], 0)}",
            _fmt(g["smooth_pct"]),
        ])
    return _render(head, rows)


def format_report(stats: dict) -> str:
    m = stats.get("manifest", {})
    head = (f"{stats.get('dataset', '')}: schema v{stats.get('schema_version', '?')}, "
            f"{m.get('shards', '?')} committed shards, {m.get('scenes', '?')} scenes, "
            f"{stats['problems']} problems, {stats['accepted']} trajectories "
            f"(train {stats.get('splits', {}).get('train', 0)}, val {stats.get('splits', {}).get('val', 0)}, "
            f"test {stats.get('splits', {}).get('test', 0)})")
    return (head + "\n" + format_table(stats) + "\n\ntrajectory quality (accepted trajectories)\n"
            + format_quality_table(stats) + "\n" + format_clearance(stats.get("clearance", {})))


def _plot_distributions(axes, table, acc: np.ndarray, st: np.ndarray, types: list[str]) -> None:
    """Histograms of EE path length and expert time per accepted trajectory, one line per scene type."""
    path_len = np.asarray(table["ee_path_length_m"].to_numpy(zero_copy_only=False), dtype=float)
    times = np.asarray(table["total_time_s"].to_numpy(zero_copy_only=False), dtype=float)
    for s in types:
        m = acc & (st == s)
        v = path_len[m & np.isfinite(path_len)]
        if len(v):
            axes[0].hist(v, bins=30, histtype="step", linewidth=1.5, label=f"{s} (n={len(v)})")
        v = times[m & np.isfinite(times)]
        if len(v):
            axes[1].hist(v, bins=30, histtype="step", linewidth=1.5, label=s)
    axes[0].set(title="EE path length of accepted trajectories", xlabel="m", ylabel="count")
    axes[1].set(title="expert time per accepted trajectory", xlabel="s", ylabel="count")
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)


def _plot_error_codes(ax, table, st: np.ndarray, types: list[str]) -> None:
    """Bars: share of problems with each of the 8 most frequent error codes, by scene type."""
    flat = pc.list_flatten(table["error_codes"].combine_chunks()).to_numpy(zero_copy_only=False)
    parents = pc.list_parent_indices(table["error_codes"].combine_chunks()).to_numpy()
    names, counts = np.unique(flat, return_counts=True)
    shown = [str(c) for c in names[np.argsort(-counts)][:8]]
    width = 0.8 / max(1, len(shown))
    x = np.arange(len(types))
    for k, code in enumerate(shown):
        has = np.zeros(table.num_rows, dtype=bool)
        has[parents[flat == code]] = True
        vals = [100.0 * (has & (st == s)).sum() / max(1, (st == s).sum()) for s in types]
        ax.bar(x + k * width, vals, width, label=code)
    ax.set_xticks(x + 0.4 - width / 2, types)
    ax.set(title="error codes by scene type (% of problems; may overlap)", ylabel="%")
    if shown:
        ax.legend(fontsize=7)


def _group_bars(ax, stats: dict, types: list[str], value, title: str, ylabel: str, err=None, hline=None) -> None:
    """Bars of `value(group)` (± `err(group)`) per scene type, one bar per expert (stats groups)."""
    per_type: dict[str, list] = {}
    for g in stats["groups"]:
        if g["scene_type"] != "all":
            per_type.setdefault(g["scene_type"], []).append(g)
    experts = sorted({g["expert"] for g in stats["groups"] if g["expert"] != "all"})
    bw, x = 0.8 / max(1, len(experts)), np.arange(len(types))
    shown = False
    for k, e in enumerate(experts):
        groups = [next((g for g in per_type.get(s, []) if g["expert"] == e), None) for s in types]
        vals = [np.nan if g is None or value(g) is None else value(g) for g in groups]
        errs = None if err is None else [0.0 if g is None or err(g) is None else err(g) for g in groups]
        ax.bar(x + k * bw, vals, bw, yerr=errs, capsize=3, label=e)
        shown |= bool(np.isfinite(vals).any())
    if not shown:
        ax.text(0.5, 0.5, "not recorded\n(the dataset predates this column)", ha="center", va="center",
                transform=ax.transAxes, color="0.4")
    ax.set_xticks(x + bw * (len(experts) - 1) / 2, types)
    ax.set(title=title, ylabel=ylabel)
    if hline is not None:
        ax.axhline(hline, color="k", linestyle="--", linewidth=1)
    if experts:
        ax.legend(fontsize=8)


def _plot_quality(axes, stats: dict, types: list[str]) -> None:
    """Acceptance and the trajectory-quality bars (axes[1, :] and axes[2, :])."""
    q = lambda name, stat: (lambda g: g["quality"][name][stat])  # noqa: E731 - a tiny accessor factory
    _group_bars(axes[1, 0], stats, types, lambda g: g["acceptance_pct"], "acceptance by scene type and expert",
                "% accepted")
    axes[1, 0].set_ylim(0, 100)
    _group_bars(axes[1, 1], stats, types, q("rotation_deg", "mean"), "hand rotation travelled (mean ± std)", "deg",
                err=q("rotation_deg", "std"))
    _group_bars(axes[1, 2], stats, types, q("rotation_beyond_direct_deg", "mean"),
                "rotation beyond the direct start→end rotation (mean ± std)", "deg",
                err=q("rotation_beyond_direct_deg", "std"))
    _group_bars(axes[2, 0], stats, types, q("first_step_ratio", "median"),
                "first step ÷ mean step (median; dashed: 5 %)", "ratio", hline=STEP_RATIO_MIN)
    _group_bars(axes[2, 1], stats, types, q("joint_step_cv", "median"),
                "CV of the joint step lengths (median; 0 = constant speed)", "std / mean")
    _group_bars(axes[2, 2], stats, types, q("duration_s", "mean"), "duration (mean ± std)", "s",
                err=q("duration_s", "std"))


def plot_stats(path: str, out_png: str) -> None:
    """A 3 x 3 PNG: EE path length and time per accepted trajectory by scene type, error codes and
    acceptance by scene type and expert, then the trajectory quality per expert x scene type (bars;
    accepted trajectories): hand rotation travelled and rotation beyond direct (mean ± std), first-step
    ratio (median, with the 5 % line), CV of the joint step lengths (median) and duration (mean ± std).
    The minimum-clearance histogram goes to FILE_clearance.png next to it (:func:`plot_clearance`;
    not written for datasets without it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds = open_dataset(path)
    table = ds.read_index(columns=STATS_COLUMNS)
    stats = compute_stats(table)
    acc = np.asarray(table["accepted"].to_numpy(zero_copy_only=False), dtype=bool)
    st = np.asarray(table["scene_type"].to_pylist() if table.num_rows < 200_000
                    else table["scene_type"].to_numpy(zero_copy_only=False))
    types = [s for s in SCENE_TYPES if s in set(st.tolist())]
    fig, axes = plt.subplots(3, 3, figsize=(17, 12))
    _plot_distributions(axes[0, :2], table, acc, st, types)
    _plot_error_codes(axes[0, 2], table, st, types)
    _plot_quality(axes, stats, types)
    fig.suptitle(f"{path}: {stats['problems']} problems, {stats['accepted']} accepted")
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    # the clearance histogram goes next to it: FILE_clearance.png
    stem, dot, ext = str(out_png).rpartition(".")
    plot_clearance(table, f"{stem}_clearance.{ext}" if dot else f"{out_png}_clearance.png")
