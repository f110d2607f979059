"""Regenerate the tiny golden dataset tests/artifacts/golden_v1/ (schema v1, one synthetic shard).

    .venv/bin/python tests/artifacts/make_golden_shard.py

Content comes from schemas.synthetic.synthetic_shard(seed=2024, number=0, num_scenes=3,
problems_per_scene=4), written by the real schemas.writer. tests/schemas/test_golden.py reads
the committed files with the current reader and with plain zarr/pyarrow and compares them to a
fresh in-memory regeneration, so a format change that breaks old datasets fails a test. Only
regenerate it on purpose (a schema version bump, or arrays added within v1), and say so in the commit.

History: regenerated when the support-volume arrays were added (still schema v1; every older array
is byte-for-byte the same content). tests/artifacts/golden_v1_pre_volumes/ is the golden dataset as
written before that (no volume arrays), kept unchanged so tests prove that older v1 datasets still
read, validate and evaluate ("no volumes"). Never regenerate that one.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

GOLDEN = Path(__file__).resolve().parent / "golden_v1"
PARAMS = dict(seed=2024, number=0, num_scenes=3, problems_per_scene=4, job_seed=7)
JOB = {"note": "golden test artifact (synthetic content)", "seed": 7}


def golden_data():
    from schemas.synthetic import synthetic_shard

    return synthetic_shard(**PARAMS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=GOLDEN)
    args = parser.parse_args()
    from schemas.writer import DatasetWriter

    if args.out.exists():
        shutil.rmtree(args.out)
    w = DatasetWriter(args.out, JOB)
    w.write_shard(golden_data())
    w.write_index()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
