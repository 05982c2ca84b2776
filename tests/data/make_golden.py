"""Regenerate the golden files of tests/test_robustness.py (run from the repository root):

    .venv/bin/python tests/data/make_golden.py

golden-ffv1.mkv (ffv1-lossless) and golden-wavelet.mkv (wavelet: lossy, affine P-frames) pack the
procedural deforming sphere (162 vertices, 4 frames) at 33 x 33. golden.json records, per file, its
sha256 and that of its decode: positions (T, M, 3) as float64 little-endian, faces (F, 3) as int64
little-endian. Regenerate only on purpose (a format change): the test exists to notice when files
made by an older gvb stop decoding to the same meshes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from geovideo_bridge.pipeline import pack, unpack
from geovideo_bridge.samples import deforming_sphere

HERE = Path(__file__).resolve().parent
FILES = {"golden-ffv1.mkv": "ffv1-lossless", "golden-wavelet.mkv": "wavelet"}


def digest(array: np.ndarray, dtype: str) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=dtype).tobytes()).hexdigest()


def main() -> None:
    anim = deforming_sphere(frames=4, subdivisions=2)
    files = {}
    for name, preset in FILES.items():
        path = HERE / name
        pack(anim, path, preset=preset, size=33)
        d = unpack(path)
        files[name] = {"preset": preset, "file_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                       "positions_shape": list(d.positions.shape), "positions_sha256": digest(d.positions, "<f8"),
                       "faces_shape": list(d.faces.shape), "faces_sha256": digest(d.faces, "<i8")}
        print(f"{path}: {path.stat().st_size} bytes, {d.positions.shape[0]} frames of {d.positions.shape[1]} vertices")
    doc = {"made_by": "tests/data/make_golden.py", "sample": "deforming_sphere(frames=4, subdivisions=2), size 33",
           "files": files}
    (HERE / "golden.json").write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
