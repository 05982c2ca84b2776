"""Make the golden files of tests/test_determinism.py (run from the repository root):

    .venv/bin/python tests/data/make_golden.py [NAME ...]

Every golden file packs the procedural deforming sphere (162 vertices, 4 frames) at 33 x 33 with
ffv1-lossless (lossless) or wavelet (lossy, affine P-frames). golden.json records, per file, its
preset, format version, sha256 and that of its decode: positions (T, M, 3) as float64
little-endian, faces (F, 3) as int64 little-endian. The test exists to notice when files made by
an older gvb stop decoding to the same meshes, so a golden file is never remade:

- golden-ffv1.mkv, golden-wavelet.mkv: format version 1, made by gvb e4bd245 (this gvb writes
  version 2 and cannot make them again);
- golden-v2-ffv1.mkv, golden-v2-wavelet.mkv: format version 2, made by this script;
- golden-v2-multipart.mkv: format version 2 with an atlas (two parts, a sphere and a torus, 4
  frames, in one 65 x 65 image, wavelet-pb, one affine map per frame), made by this script;
- golden-v3-multipart.mkv: format version 3, the same input with one affine map per chart.

Without names the script makes the files of FILES that golden.json does not list yet; with names,
those (on purpose: a format change). The other entries of golden.json stay as they are.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from geovideo_bridge.animation import Animation
from geovideo_bridge.pipeline import pack, read_header, unpack
from geovideo_bridge.samples import bending_torus, deforming_sphere

HERE = Path(__file__).resolve().parent
FILES = {"golden-v2-ffv1.mkv": ("ffv1-lossless", "sphere", 33, {}),
         "golden-v2-wavelet.mkv": ("wavelet", "sphere", 33, {}),
         "golden-v2-multipart.mkv": ("wavelet-pb", "two parts", 65, {"affine": "frame"}),
         "golden-v3-multipart.mkv": ("wavelet-pb", "two parts", 65, {"affine": "chart"})}  # one map per chart


def sample(name: str) -> Animation:
    """The golden files' inputs: the sphere, or the sphere and a torus beside it (two parts)."""
    sphere = deforming_sphere(frames=4, subdivisions=2)
    if name == "sphere":
        return sphere
    torus = bending_torus(frames=4, major=16, minor=8)
    return Animation(faces=np.concatenate([sphere.faces, torus.faces + sphere.n_vertices]),
                     positions=np.concatenate([sphere.positions, torus.positions + [3.0, 0, 0]], axis=1))


def digest(array: np.ndarray, dtype: str) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=dtype).tobytes()).hexdigest()


def main(names: list[str]) -> None:
    index = HERE / "golden.json"
    doc = json.loads(index.read_text())
    unknown = sorted(set(names) - set(FILES))
    if unknown:
        raise SystemExit(f"not a golden file this gvb makes: {', '.join(unknown)} (it makes {', '.join(FILES)})")
    for name in names or [n for n in FILES if n not in doc["files"]]:
        path, (preset, what, size, overrides) = HERE / name, FILES[name]
        pack(sample(what), path, preset=preset, size=size, overrides=overrides)
        d = unpack(path)
        doc["files"][name] = {"preset": preset, "version": read_header(path).version,
                              "file_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                              "positions_shape": list(d.positions.shape), "positions_sha256": digest(d.positions, "<f8"),
                              "faces_shape": list(d.faces.shape), "faces_sha256": digest(d.faces, "<i8")}
        print(f"{path}: {path.stat().st_size} bytes, {d.positions.shape[0]} frames of {d.positions.shape[1]} vertices")
    doc["files"] = dict(sorted(doc["files"].items()))
    index.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
