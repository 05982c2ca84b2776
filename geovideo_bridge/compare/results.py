"""results.json and results.csv: every figure of a comparison, with the machine and package versions."""

from __future__ import annotations

import csv
import json
import math
import os
import platform
from pathlib import Path

from .. import extras
from ..atomic import AtomicOutput
from .runs import Run

# the packages that make the bytes (extras.PACKAGES), and those that measure and draw the figures
PACKAGES = (*extras.PACKAGES, "scipy", "trimesh", "pymeshlab", "libigl", "matplotlib", "pyvista", "vtk", "DracoPy")
CSV_COLUMNS = ("name", "kind", "family", "codec", "status", "error", "lossless", "target_bpv", "bpv", "bytes",
               "sideband_bytes", "psnr_mean", "psnr_worst", "worst_frame", "rms_pct_mean", "rms_pct_worst",
               "hausdorff_pct_mean", "hausdorff_pct_worst", "kg", "encode_fps", "decode_fps", "encode_s", "search_s",
               "decode_s", "frame_types", "params")
NULL_MEANS = "a PSNR of an exact reconstruction (infinite), or a figure that does not apply"


def machine() -> dict:
    """The machine the figures were measured on."""
    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name")) or cpu
    except (OSError, StopIteration):
        pass
    return {"system": platform.platform(), "cpu": cpu, "cpus": os.cpu_count(), "python": platform.python_version()}


def versions() -> dict:
    """Installed versions of the packages that make or measure the figures (None where missing), ffmpeg's
    version line and PyAV's libav* versions (extras.versions)."""
    return extras.versions(PACKAGES)


def finite(value):
    """value with every non-finite float replaced by None (JSON has no infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


def csv_row(run: Run) -> dict:
    """One CSV line: the run's summary figures; params as compact JSON; empty where JSON has null."""
    d = finite(run.to_dict())
    d["params"] = json.dumps(d["params"], sort_keys=True, separators=(",", ":"))
    return {k: "" if d.get(k) is None else d[k] for k in CSV_COLUMNS}


def write_json(path: Path, doc: dict) -> None:
    with AtomicOutput(path, suffix=".json") as tmp:
        Path(tmp).write_text(json.dumps(finite(doc), indent=1, allow_nan=False) + "\n")


def write_csv(path: Path, runs: list[Run]) -> None:
    with AtomicOutput(path, suffix=".csv") as tmp:
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, CSV_COLUMNS)
            writer.writeheader()
            writer.writerows(csv_row(r) for r in runs)
