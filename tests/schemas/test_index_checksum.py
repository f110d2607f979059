"""index.parquet is covered by the manifest's checksum; manifests written before that stay readable
(validate prints a WARN line), and a bit flip in a covered index.parquet is a FAIL."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from datagen.validate import format_report, validate_dataset
from schemas.manifest import IndexEntry, Manifest
from schemas.writer import DatasetWriter

GOLDEN = Path(__file__).resolve().parents[1] / "artifacts" / "golden_v1"


def test_old_manifest_reads_and_warns():
    m = Manifest.loads((GOLDEN / "manifest.json").read_bytes())
    assert m.index is None and not m.index_covers_shards()
    report = validate_dataset(GOLDEN, sample=0)
    assert report.ok and any("no checksum in the manifest" in w for w in report.warnings)
    assert "WARN index.parquet has no checksum" in format_report(report)


def test_manifest_round_trip_with_index_entry():
    m = Manifest.loads((GOLDEN / "manifest.json").read_bytes())
    entry = IndexEntry(path="index.parquet", checksum="ab" * 16, shards=tuple(sorted(m.shard_ids())), num_rows=12)
    m2 = m.with_index(entry)
    back = Manifest.loads(m2.dumps())
    assert back.index == entry and back.index_covers_shards()
    assert back.without_shards(m.shard_ids()).shards == ()
    assert "index" not in json.loads(m.dumps())  # an old manifest is rewritten unchanged


def test_write_index_records_checksum_and_a_flip_fails(tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(GOLDEN, ds)
    job = json.loads((ds / "manifest.json").read_text())["job"]
    DatasetWriter(ds, job=job, resume=True).write_index()
    m = Manifest.loads((ds / "manifest.json").read_bytes())
    assert m.index_covers_shards() and m.index.num_rows == 12
    report = validate_dataset(ds, sample=0)
    assert report.ok and not report.warnings
    raw = bytearray((ds / "index.parquet").read_bytes())
    raw[len(raw) // 2] ^= 0x04
    (ds / "index.parquet").write_bytes(bytes(raw))
    report = validate_dataset(ds, sample=0)
    assert [str(f).split(":")[0] for f in report.findings] == ["index.parquet"]
    assert "checksum mismatch" in report.findings[0].message
    from mpigen.cli import _run

    assert _run(["stats", str(ds)]) == 1  # stats from a damaged index would be silently wrong
    (ds / "index.parquet").unlink()
    report = validate_dataset(ds, sample=0)
    assert any(f.where == "index.parquet" and "missing" in f.message for f in report.findings)
