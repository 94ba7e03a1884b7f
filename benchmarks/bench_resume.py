"""How long a resume with nothing left to compute takes: every chunk file read whole,
its page checksums, record and content checksum verified, against a baseline of reading
the same files with no check, measured in the same run.

Run from the repository root (about 1 minute):

    python benchmarks/bench_resume.py [--repeats 5] --out docs/bench
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from cpsmc.studies.campaign import parse_spec, run_campaign

#: 240 chunks: 2 points x 1200 runs in chunks of 10, 10 steps each (the runs are cheap;
#: the files are what a resume reads).
SPEC = {
    "campaign": {
        "scenario": "paper",
        "runs": 1200,
        "seed": 7,
        "chunk": 10,
        "controllers": ["PSMC"],
        "steps": 10,
    },
    "sweep": {"axes": {"controller.N": [9, 12]}},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", required=True, help="folder to write resume.md and resume.json into")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch) / "campaign"
        run_campaign(parse_spec(SPEC), folder, report=False, workers=2)
        files = sorted((folder / "results").glob("*.parquet"))
        plain, resume = [], []
        for _ in range(args.repeats):
            start = time.perf_counter()
            for path in files:
                pq.read_table(path)
            plain.append(time.perf_counter() - start)
            start = time.perf_counter()
            run_campaign(parse_spec(SPEC), folder, resume=True, report=False)
            resume.append(time.perf_counter() - start)
    results = {
        "chunks": len(files),
        "repeats": args.repeats,
        "read_without_checks_s": statistics.median(plain),
        "resume_s": statistics.median(resume),
    }
    results["ratio"] = results["resume_s"] / results["read_without_checks_s"]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "resume.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    (out / "resume.md").write_text(
        "# Resuming a campaign with nothing left to compute\n\n"
        f"`python benchmarks/bench_resume.py --repeats {args.repeats} --out docs/bench`; medians.\n\n"
        "| chunks | read every file, no check (baseline) | `run_campaign(resume=True)`: every check | ratio |\n"
        "|---|---|---|---|\n"
        f"| {len(files)} | {results['read_without_checks_s']:.3f} s | {results['resume_s']:.3f} s | "
        f"{results['ratio']:.1f} |\n",
        encoding="utf-8",
    )
    print(json.dumps(results))


if __name__ == "__main__":
    main()
