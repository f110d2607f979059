"""`mpigen validate`: is a dataset what its manifest says, and are its trajectories still valid?

Checks, each reported as a Finding naming the file / chunk / shard / row:
 1. schema version and manifest (open_dataset raises SchemaVersionError / DatasetNotFoundError);
 2. per committed shard: every listed file present with its checksum, no unlisted file
    (schemas.integrity.check_files); every array present with the format's dtype and shape and
    decodable chunk by chunk (check_arrays);
 3. index vs shard rows: row counts, split and shard columns, accepted rows <-> trajectory rows,
    problem_id and scene_row arrays, problem_id unique across the dataset, each scene in one split,
    index.parquet (when current) equal to the per-shard rows;
 4. re-verification of a random sample (``--all``: every one) of accepted trajectories with the
    same motion certificate and clearance margin as at generation (experts.verify.verify, the job's
    verify config; robot.collision.certify) on a problem rebuilt from the stored arrays: obstacles, start = first
    step, target pose, and the goal's support volume and negative volumes), so `wrong_volume` is
    re-checked too. A shard written before the volume arrays existed has no volumes: its
    trajectories are re-verified without `wrong_volume`, and a note says so.
 5. index.parquet against the manifest's checksum of it (`Manifest.index`, when it covers the
    committed shards); a manifest written before index checksums existed gets a WARN line.
Every fault is a FAIL line, never a crash: a shard whose files fail is not re-verified (a note
says so), and a re-verification that cannot read its inputs is a finding too. Uncommitted
leftovers in shards/ are reported as notes, not failures. `--repair` (datagen.repair) regenerates
the shards with findings.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow.compute as pc

from schemas.arrays import OBSTACLE_ARRAYS
from schemas.index import check_values, conform
from schemas.integrity import Finding, check_arrays, check_files
from schemas.layout import INDEX_PATH, SHARDS_DIR
from schemas.reader import Dataset, open_dataset
from schemas.storage import digest


@dataclass
class ValidationReport:
    """Findings (failures) and notes of one validation."""

    path: str
    schema_version: int
    shards: int = 0
    problems: int = 0
    trajectories: int = 0
    reverified: int = 0
    findings: list[Finding] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.findings

    def to_dict(self) -> dict:
        return {"path": self.path, "schema_version": self.schema_version, "ok": self.ok, "shards": self.shards,
                "problems": self.problems, "trajectories": self.trajectories, "reverified": self.reverified,
                "findings": [str(f) for f in self.findings], "notes": self.notes, "warnings": self.warnings}


def _check_rows(ds: Dataset, report: ValidationReport) -> dict:
    """Index vs shard rows; returns {shard_id: table} of readable shard rows."""
    tables = {}
    all_ids: list[np.ndarray] = []
    id_shards: list[np.ndarray] = []
    shard_names: list[str] = []
    scene_split: dict[int, str] = {}
    for e in ds.shards():
        where = e.index_path
        try:
            t = conform(ds.location.read_parquet(e.index_path))
        except Exception as exc:  # noqa: BLE001 - any unreadable file is a finding
            report.findings.append(Finding(where, f"unreadable index rows: {type(exc).__name__}: {exc}"))
            continue
        tables[e.id] = t
        for p in check_values(t):
            report.findings.append(Finding(where, p))
        if t.num_rows != e.num_problems:
            report.findings.append(Finding(where, f"{t.num_rows} rows, manifest says {e.num_problems}"))
        if t.num_rows and pc.any(pc.not_equal(t["shard"], e.id)).as_py():
            report.findings.append(Finding(where, f"column shard is not {e.id!r} in every row"))
        if t.num_rows and pc.any(pc.not_equal(t["split"], e.split)).as_py():
            report.findings.append(Finding(where, f"column split is not {e.split!r} in every row"))
        acc = np.asarray(t["accepted"].to_numpy(zero_copy_only=False), bool)
        rows = t["row"].to_numpy()
        if int(acc.sum()) != e.num_trajectories:
            report.findings.append(Finding(where, f"{int(acc.sum())} accepted rows, shard has {e.num_trajectories} trajectories"))
        if sorted(rows[acc].tolist()) != list(range(int(acc.sum()))) or np.any(rows[~acc] != -1):
            report.findings.append(Finding(where, "column row is not 0..n-1 over accepted rows and -1 elsewhere"))
        pids = t["problem_id"].to_numpy()
        all_ids.append(pids)
        id_shards.append(np.full(len(pids), len(id_shards)))
        shard_names.append(e.id)
        for sid in np.unique(t["scene_id"].to_numpy()):
            s = scene_split.setdefault(int(sid), e.split)
            if s != e.split:
                report.findings.append(Finding(where, f"scene {int(sid)} is in splits {s} and {e.split}"))
        try:
            shard = ds.open_shard(e)
            arr_pids = shard.read("problem_id")
            arr_scene_rows = shard.read("scene_row")
            if len(arr_pids) == len(rows[acc]) and not np.array_equal(arr_pids[rows[acc]], pids[acc]):
                report.findings.append(Finding(f"{e.path}/problem_id", "does not match the index rows"))
            if len(arr_scene_rows) == len(rows[acc]) and not np.array_equal(
                    arr_scene_rows[rows[acc]], t["scene_row"].to_numpy()[acc]):
                report.findings.append(Finding(f"{e.path}/scene_row", "does not match the index rows"))
        except Exception as exc:  # noqa: BLE001
            report.findings.append(Finding(e.path, f"cannot compare arrays with index: {type(exc).__name__}: {exc}"))
    ids = np.concatenate(all_ids) if all_ids else np.zeros(0, np.int64)
    owners = np.concatenate(id_shards) if id_shards else np.zeros(0, np.int64)
    uniq, first, counts = np.unique(ids, return_index=True, return_counts=True)
    for pid in uniq[counts > 1][:20]:
        where = sorted({shard_names[o] for o in owners[ids == pid]})
        report.findings.append(Finding(f"{SHARDS_DIR}/{where[0]}.parquet",
                                       f"problem_id {int(pid)} appears more than once (shards {', '.join(where)})"))
    _check_index(ds, tables, uniq, report)
    return tables


def _check_index(ds: Dataset, tables: dict, uniq: np.ndarray, report: ValidationReport) -> None:
    """index.parquet: its checksum (when the manifest records one for the committed shards), then
    its rows against the shards'."""
    m = ds.manifest
    exists = ds.location.exists(INDEX_PATH)
    if m.index_covers_shards():
        if not exists:
            report.findings.append(Finding(INDEX_PATH, "missing (its checksum is in the manifest)"))
            return
        try:
            found = digest(ds.location.read_bytes(INDEX_PATH))
        except OSError as exc:
            report.findings.append(Finding(INDEX_PATH, f"unreadable: {type(exc).__name__}: {exc}"))
            return
        if found != m.index.checksum:
            report.findings.append(Finding(INDEX_PATH, f"checksum mismatch: manifest {m.index.checksum}, file {found}"))
            return
    elif exists and ds._index_is_current():  # noqa: SLF001 - same package family; reader decides currency
        report.warnings.append(f"{INDEX_PATH} has no checksum in the manifest (written by an mpigen before index "
                               f"checksums, or a job killed while writing it): its bytes are not verified; "
                               f"`mpigen validate --repair` or `generate --resume` adds one")
    if ds._index_is_current():  # noqa: SLF001
        try:
            whole = ds.location.read_parquet(INDEX_PATH, columns=["problem_id", "shard"])
            expect = sum(t.num_rows for t in tables.values())
            if whole.num_rows != expect or not np.array_equal(np.unique(whole["problem_id"].to_numpy()), uniq):
                report.findings.append(Finding(INDEX_PATH, f"{whole.num_rows} rows do not match the shards' {expect}"))
        except Exception as exc:  # noqa: BLE001
            report.findings.append(Finding(INDEX_PATH, f"unreadable: {type(exc).__name__}: {exc}"))
    elif exists:
        report.notes.append(f"{INDEX_PATH} does not list the committed shards (job running or killed); "
                            f"per-shard rows were used")


def _samples(tables: dict, sample: int | None, seed: int) -> list[tuple]:
    """The accepted rows to re-verify, (shard id, row, expert, problem id, scene type, problem
    type), in a stable order: `sample` of them drawn with `seed` (None: all)."""
    candidates = []
    for sid, t in sorted(tables.items()):
        acc = t.filter(t["accepted"])
        for r in zip(acc["row"].to_pylist(), acc["expert"].to_pylist(), acc["problem_id"].to_pylist(),
                     acc["scene_type"].to_pylist(), acc["problem_type"].to_pylist()):
            candidates.append((sid, *r))
    if not candidates:
        return []
    if sample is None:  # --all
        picks = np.arange(len(candidates))
    else:
        picks = np.random.default_rng(seed).choice(len(candidates), size=min(sample, len(candidates)), replace=False)
    return [candidates[k] for k in sorted(picks.tolist())]


def _verify_config(job, expert: str):
    """The job's verification config of `expert` (None: a foreign job config, verify with defaults)."""
    if job is None:
        return None
    try:
        return job.expert_config(expert).verify
    except Exception:  # noqa: BLE001
        return None


def _stored_problem(ds: Dataset, shard, pick: tuple, report: ValidationReport):
    """(trajectory float64 (50, 7), PlanningProblem) of one stored row, rebuilt from the shard
    alone; None (and a finding) when its arrays cannot be read or are unusable."""
    from robot.primitives import Obstacles
    from robot.transforms import pose7_to_matrix
    from scenes.problem import Candidate, PlanningProblem

    from schemas.index import job_finger_width

    sid, row, expert, pid, stype, ptype = pick
    try:
        traj = shard.trajectory(row).astype(np.float64)
        target = shard.array("target_pose")[row].astype(np.float64)
        scene = shard.scene(int(shard.array("scene_row")[row]))
        obstacles = Obstacles.from_arrays(**{n: np.asarray(scene[n], np.float64) for n in OBSTACLE_ARRAYS})
        volume, negatives = shard.volumes(row)
    except Exception as exc:  # noqa: BLE001 - a damaged input is a finding, never a crash
        report.findings.append(Finding(f"{SHARDS_DIR}/{sid}.zarr row {row}",
                                       f"problem {pid}: cannot read it for re-verification: "
                                       f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"))
        return None
    try:
        goal = Candidate(config=traj[-1], pose=pose7_to_matrix(target),
                         volume=None if volume is None else _cuboid(volume),
                         negative_volumes=tuple(_cuboid(v) for v in negatives))
    except ValueError as exc:
        report.findings.append(Finding(f"{shard.entry.path} row {row}",
                                       f"problem {pid}: stored target or volumes unusable: {exc}"))
        return None
    return traj, PlanningProblem(start_config=traj[0], goal=goal, obstacles=obstacles, scene_type=stype,
                                 problem_type=ptype, name=f"{sid}/row{row}", finger_width=job_finger_width(ds.job))


def _reverify(ds: Dataset, tables: dict, report: ValidationReport, sample: int, seed: int) -> None:
    from datagen.config import JobConfig
    from experts.verify import verify

    picks = _samples(tables, sample, seed)
    if not picks:
        return
    try:
        job = JobConfig.from_mapping({k: v for k, v in ds.job.items() if k != "total_scenes"})
    except Exception:  # noqa: BLE001 - a foreign job config: verify with defaults
        job = None
    shards: dict[str, object] = {}
    without_volumes: set[str] = set()
    for pick in picks:
        sid, row, expert, pid = pick[:4]
        try:
            shard = shards.setdefault(sid, ds.open_shard(sid))
        except Exception as exc:  # noqa: BLE001 - a damaged input is a finding, never a crash
            report.findings.append(Finding(f"{SHARDS_DIR}/{sid}.zarr row {row}",
                                           f"problem {pid}: cannot read it for re-verification: "
                                           f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"))
            continue
        stored = _stored_problem(ds, shard, pick, report)
        if stored is None:
            continue
        if not shard.has_volumes:
            without_volumes.add(sid)
        traj, problem = stored
        # the same certificate as at generation (robot.collision.certify, the job's clearance margin)
        try:
            codes = list(verify(traj, problem, config=_verify_config(job, expert)))
        except Exception as exc:  # noqa: BLE001 - e.g. non-finite stored values
            report.findings.append(Finding(f"{shard.entry.path} row {row}",
                                           f"problem {pid}: re-verification failed: {type(exc).__name__}: {exc}"))
            continue
        report.reverified += 1
        if codes:
            report.findings.append(Finding(f"{shard.entry.path} row {row}",
                                           f"problem {pid} ({expert}) fails re-verification: {', '.join(codes)}"))
    for sid in sorted(without_volumes):
        report.notes.append(f"shard {sid} stores no support volumes (written before they were added): "
                            f"wrong_volume not re-checked there")


def _cuboid(box):
    from robot.primitives import Cuboid

    return Cuboid(center=box.center, dims=box.dims, quat=box.quat)


def validate_dataset(path: str, *, sample: int | None = 8, seed: int = 0, reverify: bool = True) -> ValidationReport:
    """Run every check; see the module docstring. ``sample=None`` re-verifies every accepted trajectory.

    Raises:
        DatasetNotFoundError, SchemaVersionError: not a readable mpigen dataset.
    """
    ds = open_dataset(path)
    report = ValidationReport(path=str(path), schema_version=ds.schema_version)
    entries = ds.shards()
    report.shards = len(entries)
    report.problems = sum(e.num_problems for e in entries)
    report.trajectories = sum(e.num_trajectories for e in entries)
    for e in entries:
        for check in (check_files, check_arrays):
            try:
                report.findings.extend(check(ds.location, e))
            except Exception as exc:  # noqa: BLE001 - an unreadable file is a finding, never a crash
                report.findings.append(Finding(e.path, f"unreadable: {type(exc).__name__}: {exc}"))
    listed = {n for e in entries for n in (e.path.split("/")[-1], e.index_path.split("/")[-1])}
    for name in ds.location.listdir(SHARDS_DIR):
        if name not in listed:
            report.notes.append(f"{SHARDS_DIR}/{name} is not committed (leftover of an interrupted job; "
                                f"the next `generate --resume` deletes it)")
    tables = _check_rows(ds, report)
    damaged = set(damaged_shards(ds, report))
    if reverify and (sample is None or sample > 0):
        intact = {sid: t for sid, t in tables.items() if sid not in damaged}
        if damaged:
            report.notes.append(f"not re-verified: {len(damaged)} damaged shard(s) ({', '.join(sorted(damaged))})")
        _reverify(ds, intact, report, sample, seed)
    return report


def damaged_shards(ds: Dataset, report: ValidationReport) -> dict[str, list[Finding]]:
    """{shard id: findings} of the committed shards that the report's findings name."""
    from datagen.repair import shard_of

    out: dict[str, list[Finding]] = {}
    for f in report.findings:
        sid = shard_of(f.where, ds.manifest)
        if sid is not None:
            out.setdefault(sid, []).append(f)
    return out


def format_report(report: ValidationReport) -> str:
    lines = [f"{report.path}: schema v{report.schema_version}, {report.shards} shards, {report.problems} problems, "
             f"{report.trajectories} trajectories; re-verified {report.reverified}"]
    lines += [f"note: {n}" for n in report.notes]
    lines += [f"WARN {w}" for w in report.warnings]
    lines += [f"FAIL {f}" for f in report.findings]
    lines.append("OK" if report.ok else f"INVALID: {len(report.findings)} problem(s)")
    return "\n".join(lines)
