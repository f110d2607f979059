"""Repairing a dataset: a committed shard that fails its checksums is uncommitted and regenerated.

Shards are pure functions of (job config, seed, shard): `datagen.sharding` derives every scene's rng,
split and shard from (seed, scene index), so a shard dropped from the manifest is rebuilt by the
next `generate --resume` from the job config stored in the manifest: the same scenes, problems,
ids and rows (the experts' trajectories are the planner's answer under its time budget and may
differ in their bits from the lost ones; they are verified like any other).

- `generate --resume` (`datagen.driver.run_job(resume=True)`) calls `uncommit_damaged_shards`
  under the writer lease before it plans: every committed shard's files are checked against the
  manifest's checksums (schemas.integrity.check_files: a full read of the dataset), and a failing
  shard is uncommitted with one line saying so; the job then regenerates it like any missing
  shard, and rewrites index.parquet and its checksum.
- `mpigen validate --repair` runs validate, uncommits every shard with a finding (under the lease),
  then resumes the job the same way and validates again.
"""

from __future__ import annotations

from collections.abc import Mapping

from schemas.integrity import check_files
from schemas.layout import MANIFEST_PATH
from schemas.manifest import Manifest
from schemas.storage import Location
from schemas.writer import first_difference


def damaged_shards(location: Location, manifest: Manifest) -> dict[str, list]:
    """{shard id: its Findings} for committed shards whose files fail the manifest's checksums."""
    out = {}
    for entry in manifest.shards:
        try:
            findings = check_files(location, entry)
        except OSError as exc:
            from schemas.integrity import Finding

            findings = [Finding(entry.path, f"unreadable: {type(exc).__name__}: {exc}")]
        if findings:
            out[entry.id] = findings
    return out


def uncommit_shards(location: Location, manifest: Manifest, reasons: Mapping[str, list], log) -> Manifest:
    """Rewrite the manifest without the shards in `reasons` (one line each); returns the new manifest.

    Their files become uncommitted leftovers, which the next DatasetWriter deletes. Call it only
    while holding the writer lease.
    """
    if not reasons:
        return manifest
    for sid in sorted(reasons):
        findings = reasons[sid]
        more = f" and {len(findings) - 1} more" if len(findings) > 1 else ""
        log(f"shard {sid} is damaged ({findings[0]}{more}): uncommitted, it will be regenerated")
    new = manifest.without_shards(reasons)
    location.write_atomic(MANIFEST_PATH, new.dumps())
    return new


def uncommit_damaged_shards(config, log) -> list[str]:
    """`generate --resume`: uncommit committed shards of `config.output` that fail their checksums.

    Does nothing when there is no manifest, or when its job differs from `config` (the writer then
    refuses the resume, and nothing may have been changed).

    Returns:
        the uncommitted shard ids.
    """
    location = Location(config.output, dict(config.storage_options) or None)
    if not location.exists(MANIFEST_PATH):
        return []
    manifest = Manifest.loads(location.read_bytes(MANIFEST_PATH), where=location.path(MANIFEST_PATH))
    if not manifest.shards or first_difference(manifest.job, config.to_dict(content_only=True)) is not None:
        return []
    bad = damaged_shards(location, manifest)
    uncommit_shards(location, manifest, bad, log)
    return sorted(bad)


def shard_of(where: str, manifest: Manifest) -> str | None:
    """The committed shard a finding's `where` names (its folder, its Parquet rows), or None."""
    for e in manifest.shards:
        for prefix in (e.path, e.index_path):
            if where == prefix or where.startswith(prefix + "/") or where.startswith(prefix + " "):
                return e.id
    return None


def repair_dataset(path: str, reasons: Mapping[str, list], *, address: str | None = None, progress: bool = False,
                   log=None):
    """Uncommit the shards in `reasons` ({id: findings}) under the writer lease, then resume the
    dataset's job to regenerate them (and rewrite index.parquet with its checksum).

    Returns:
        the JobSummary of the resumed job.

    Raises:
        OutputBusyError: another job writes the dataset.
        DatasetExistsError, JobConfigError: the manifest's job cannot be resumed by this mpigen.
    """
    import sys

    from datagen.config import JobConfig
    from datagen.driver import run_job
    from datagen.lease import WriterLease

    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    location = Location(path)
    with WriterLease.acquire(path, log=log):
        manifest = Manifest.loads(location.read_bytes(MANIFEST_PATH), where=location.path(MANIFEST_PATH))
        config = JobConfig.from_mapping({**manifest.job, "output": str(path)})
        uncommit_shards(location, manifest, {k: v for k, v in reasons.items() if k in manifest.shard_ids()}, log)
    # the lease is taken again by run_job (a job that slips in between is refused by it, or is
    # itself a resume that regenerates the same shards)
    return run_job(config, address=address, resume=True, progress=progress, log=log)
