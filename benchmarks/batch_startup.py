"""What starting `gvb batch`'s local cluster costs, workers spawned or forked from a forkserver.

    python benchmarks/batch_startup.py [--workers 2] [--repeat 3]

Each run, in a fresh interpreter: batch.dask_client(N) with distributed.worker.multiprocessing-method
"spawn" (a fresh interpreter per worker, as before) or this checkout's choice (forkserver where the
platform has one), then every worker imports gvb's pack stack (geovideo_bridge.pipeline.pack, what
its first pack task imports). Wall seconds until every worker is ready, and CPU seconds of every
process of the run (the script adopts orphans: the forkserver and its workers count). Interleaved;
medians.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from batch import reap_orphans, subreaper  # noqa: E402  (this folder's benchmarks/batch.py)

CHILD = r"""
import sys, time
import geovideo_bridge.batch as b

def ready():
    import geovideo_bridge.pipeline.pack  # noqa: F401
    return True

if __name__ == "__main__":
    method, n = sys.argv[1], int(sys.argv[2])
    t0 = time.perf_counter()
    if method == "spawn":  # dask_client then chooses spawn
        b.multiprocessing.get_all_start_methods = lambda: ["spawn"]
    with b.dask_client(n) as client:
        assert all(client.run(ready).values())
        print(time.perf_counter() - t0)
"""


def run(method: str, workers: int, script: Path) -> tuple[float, float]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run([sys.executable, "-P", str(script), method, str(workers)], capture_output=True, text=True,
                         check=True, env={**os.environ, "PYTHONPATH": str(ROOT)}).stdout
    reap_orphans()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(out.split()[-1]), after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    subreaper()
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "start.py"  # a file, so that spawned workers can import the main module
        script.write_text(CHILD)
        times: dict[str, list[tuple[float, float]]] = {"spawn": [], "this checkout": []}
        for _ in range(args.repeat):
            for method in times:
                times[method].append(run("spawn" if method == "spawn" else "default", args.workers, script))
    print(f"# {os.cpu_count()} cores; a local cluster of {args.workers} workers, each importing the pack stack; "
          f"median of {args.repeat}")
    for method, values in times.items():
        print(f"{method:<14} ready after {statistics.median(w for w, _ in values):6.2f} s  "
              f"CPU {statistics.median(c for _, c in values):6.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
