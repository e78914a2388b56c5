"""Synthetic-data generation speed: objects per second (24 renderings + binvox each).

    .venv/bin/python benchmarks/bench_synth.py [--objects-per-category N] [--workers K]

Generates a dataset into a temporary folder with `lego.data.synth.generate` and prints one
JSON line: objects, workers, seconds (wall, including the process pool's start) and
objects_per_second, plus the single-process CPU seconds per object of a few objects.
"""

import argparse
import json
import os
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects-per-category", type=int, default=4)
    parser.add_argument("--workers", type=int, default=None, help="default: all cores")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from lego.data import synth, taxonomy

    workers = args.workers or os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        synth.generate(Path(tmp) / "ds", args.objects_per_category, args.seed, workers, progress=False)
        wall = time.perf_counter() - start
        cpu_start = time.process_time()
        n_cpu = len(taxonomy.CATEGORIES)
        for tid in taxonomy.CATEGORIES:  # one object per category in this process, for CPU time
            synth.write_object(Path(tmp) / "cpu", synth.make_object(tid, 10_000, args.seed))
        cpu_per_object = (time.process_time() - cpu_start) / n_cpu
    n = args.objects_per_category * len(taxonomy.CATEGORIES)
    print(json.dumps({"benchmark": "synth", "objects": n, "workers": workers, "seconds": round(wall, 2),
                      "objects_per_second": round(n / wall, 2),
                      "cpu_seconds_per_object": round(cpu_per_object, 4),
                      "load_average": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
