"""Statistics of a dataset's committed shards, from its Parquet index only (fast at 3.27 M rows).

Per (scene type, expert), per expert and overall: problems, accepted, acceptance %, failure modes
(% of problems with env_collision, self_collision, joint_limit, timeout), the share of problems
whose final pose is within 1 cm / 5 cm / 15° / 30° of the target, time per accepted trajectory
(median and p95 of total_time_s, and all expert time / accepted), EE path length and orientation
travelled (mean ± std over accepted) and smooth % (SPARC of joint and EE speed both < -1.6, the
paper's reading).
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
STATS_COLUMNS = ["scene_type", "expert", "accepted", "error_codes", "total_time_s", "ee_path_length_m",
                 "ee_rotation_deg", "sparc_joint", "sparc_ee", "final_position_error_m",
                 "final_rotation_error_deg"]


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
    return out


def compute_stats(table: pa.Table) -> dict:
    """Statistics of an index table (schemas.index columns). Returns plain JSON values."""
    n = table.num_rows
    cols: dict[str, np.ndarray] = {}
    for c in ("total_time_s", "ee_path_length_m", "ee_rotation_deg", "sparc_joint", "sparc_ee",
              "final_position_error_m", "final_rotation_error_deg"):
        cols[c] = np.asarray(table[c].to_numpy(zero_copy_only=False), dtype=np.float64)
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
    return {"problems": n, "accepted": int(cols["accepted"].sum()), "groups": groups}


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
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.rjust(wd) if i > 1 else h.ljust(wd) for i, (h, wd) in enumerate(zip(head, widths)))]
    lines.append("  ".join("-" * wd for wd in widths))
    for r in rows:
        lines.append("  ".join(c.rjust(wd) if i > 1 else c.ljust(wd) for i, (c, wd) in enumerate(zip(r, widths))))
    return "\n".join(lines)


def format_report(stats: dict) -> str:
    m = stats.get("manifest", {})
    head = (f"{stats.get('dataset', '')}: schema v{stats.get('schema_version', '?')}, "
            f"{m.get('shards', '?')} committed shards, {m.get('scenes', '?')} scenes, "
            f"{stats['problems']} problems, {stats['accepted']} trajectories "
            f"(train {stats.get('splits', {}).get('train', 0)}, val {stats.get('splits', {}).get('val', 0)}, "
            f"test {stats.get('splits', {}).get('test', 0)})")
    return head + "\n" + format_table(stats)


def plot_stats(path: str, out_png: str) -> None:
    """Histograms: EE path length and time per accepted trajectory by scene type, failure modes
    and acceptance by scene type (2 x 2 PNG)."""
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
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    path_len = np.asarray(table["ee_path_length_m"].to_numpy(zero_copy_only=False), dtype=float)
    times = np.asarray(table["total_time_s"].to_numpy(zero_copy_only=False), dtype=float)
    for s in types:
        m = acc & (st == s)
        v = path_len[m & np.isfinite(path_len)]
        if len(v):
            axes[0, 0].hist(v, bins=30, histtype="step", linewidth=1.5, label=f"{s} (n={len(v)})")
        v = times[m & np.isfinite(times)]
        if len(v):
            axes[0, 1].hist(v, bins=30, histtype="step", linewidth=1.5, label=s)
    axes[0, 0].set(title="EE path length of accepted trajectories", xlabel="m", ylabel="count")
    axes[0, 1].set(title="expert time per accepted trajectory", xlabel="s", ylabel="count")
    for ax in axes[0]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    per_type = {}
    for g in stats["groups"]:
        if g["scene_type"] != "all":
            per_type.setdefault(g["scene_type"], []).append(g)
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
        axes[1, 0].bar(x + k * width, vals, width, label=code)
    axes[1, 0].set_xticks(x + 0.4 - width / 2, types)
    axes[1, 0].set(title="error codes by scene type (% of problems; a problem may have several)", ylabel="%")
    if shown:
        axes[1, 0].legend(fontsize=8)
    experts = sorted({g["expert"] for g in stats["groups"] if g["expert"] != "all"})
    for k, e in enumerate(experts):
        vals = [next((g["acceptance_pct"] or 0 for g in per_type.get(s, []) if g["expert"] == e), 0) for s in types]
        axes[1, 1].bar(x + k * 0.4, vals, 0.4, label=e)
    axes[1, 1].set_xticks(x + 0.2 * (len(experts) - 1), types)
    axes[1, 1].set(title="acceptance by scene type and expert", ylabel="% accepted", ylim=(0, 100))
    if experts:
        axes[1, 1].legend(fontsize=8)
    fig.suptitle(f"{path}: {stats['problems']} problems, {stats['accepted']} accepted")
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
