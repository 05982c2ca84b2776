"""The three glTF samples of ../shared/data/gltf through whole `gvb` commands (issue 12's targets).

    python benchmarks/gltf_samples.py [--validator DIR] [--extra]

For each of RiggedFigure, AnimatedMorphSphere and MorphStressTest:
1. `gvb pack IN -o A.mkv` with default options, `gvb unpack A.mkv -o grid.glb --format glb`: the
   image size gvb chose, parts, bytes, the rate search's passes (with --bpv), and the Khronos glTF
   validator's error count on the GLB.
2. `gvb pack IN -o K.mkv --keep-connectivity` (lossless, defaults otherwise), then
   `gvb unpack K.mkv -o own.glb --format glb --original-connectivity` (and `--format obj`, `usd`):
   whether the GLB has the input's vertex count, faces, corner UVs and materials (names and texture
   files), its KG error (Karni & Gotsman, % over all frames, against the input's own vertices), and
   the validator's errors; OBJ and USD are read back and checked the same way (KG too). Then how
   the own vertices are read from that file: KG of the least-squares read over each face's chart
   triangle (gim/original.py vertex_reader, what unpack does) against interpolating the image at
   each vertex's place (original.sample, what unpack did before), the reader's set-up seconds and
   milliseconds a frame (CPU time), and the own-mesh attachment's bytes without and with the corner
   places the least-squares read needs.
3. The same with `-p wavelet-pb --bpv 4` (lossy).
With --weights W,..., the least-squares read also with each regularizer weight W (original.REGULARIZER:
how much the bilinear read counts against the pixels), for the choice of the default weights.
With --npz, ../shared/data/pcow.npz and chickenCrossing.npz too (--keep-connectivity, lossless: the
read comparison and the GLB unpack time). With --extra, RiggedFigure and AnimatedMorphSphere also at --size 257, and AnimatedMorphSphere with
--param-frame 160 (why their KG misses 1 % at the chosen size: see the closing note); --only NAME
runs the rows of one sample. The validator is the npm package gltf-validator, run with node from DIR
(default /tmp/node_modules/gltf-validator); without it the column says "-".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from geovideo_bridge.formats import load_animation
from geovideo_bridge.gim import original
from geovideo_bridge.metrics import kg_error
from geovideo_bridge.pipeline.unpack import decode_images, open_packed

ROOT = Path(__file__).resolve().parents[1]
GLTF = ROOT.parent / "shared" / "data" / "gltf"
SAMPLES = ("RiggedFigure", "AnimatedMorphSphere", "MorphStressTest")
LOSSY = ["-p", "wavelet-pb", "--bpv", "4"]
VALIDATE_JS = """const v = require(process.argv[2]); const fs = require('fs');
v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[3])))
 .then(r => console.log(JSON.stringify({errors: r.issues.numErrors, warnings: r.issues.numWarnings})));"""


def gvb(*argv: str) -> tuple[float, str]:
    """Run one gvb command in a fresh interpreter: (wall seconds, its stdout + stderr)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-P", "-m", "geovideo_bridge.cli", *argv], capture_output=True,
                         text=True, env=env)
    seconds = time.perf_counter() - t0
    if run.returncode != 0:
        raise RuntimeError(f"gvb {' '.join(argv)} failed: {run.stderr.strip()[-300:]}")
    return seconds, run.stdout + run.stderr


def validate(validator: Path | None, glb: Path, work: Path) -> str:
    """The validator's "errors/warnings" for a GLB, or "-" without it."""
    if validator is None:
        return "-"
    script = work / "validate.js"
    script.write_text(VALIDATE_JS)
    out = subprocess.run(["node", str(script), str(validator), str(glb)], capture_output=True, text=True, timeout=300)
    report = json.loads(out.stdout)
    return f"{report['errors']}/{report['warnings']}"


def own_mesh_checks(src, back) -> dict:
    """What the own mesh keeps of the input: vertex count, faces, corner UVs, materials, KG error."""
    same_v = back.n_vertices == src.n_vertices
    faces = same_v and np.array_equal(back.faces, src.faces)
    if src.uv is None:
        uv = "none" if back.uv is None else "extra"
    else:
        # OBJ writes %.9g of float32 values: compare in float32 where the file is text
        a, b = src.uv[src.faces_uv], back.uv[back.faces_uv] if back.uv is not None else None
        uv = "yes" if b is not None and (np.array_equal(a, b) or np.array_equal(a.astype(np.float32),
                                                                                  b.astype(np.float32))) else "NO"
    names = lambda m: [x.name.replace(" ", "_") if x.name else None for x in m.materials]  # noqa: E731
    mats = "-" if not src.materials else (
        "yes" if names(back) == names(src) and [x.texture_file for x in back.materials]
        == [x.texture_file for x in src.materials] and np.array_equal(back.face_materials, src.face_materials)
        else "NO")
    kg = kg_error(src.positions, back.positions) if same_v else float("nan")
    return {"vertices": f"{back.n_vertices}/{src.n_vertices}", "faces": "yes" if faces else "NO", "uv": uv,
            "materials": mats, "kg": kg}


WEIGHTS: list[float] = []  # --weights: the least-squares read also with these regularizer weights


def read_comparison(src, packed: Path) -> str:
    """The own vertices of a --keep-connectivity file read by least squares and bilinearly: KG of each."""
    file, sideband = open_packed(packed)
    data = file.attachments[original.ATTACHMENT]
    orig = original.decode(data, sideband.image.size, packed)
    without = len(original.encode(dataclasses.replace(orig, corners=None), sideband.image.size))
    images = [image for _, image in decode_images(file, sideband)]
    t0 = time.process_time()
    read = original.vertex_reader(orig, sideband.image.size, 0, sideband.codec.lossless)
    t1 = time.process_time()
    ls = np.stack([read(image) for image in images])
    t2 = time.process_time()
    bilinear = np.stack([original.sample(image, orig.places) for image in images])
    t3 = time.process_time()
    chosen = original.REGULARIZER
    others = []
    for w in WEIGHTS:
        original.REGULARIZER = {True: w, False: w}
        read_w = original.vertex_reader(orig, sideband.image.size, 0, sideband.codec.lossless)
        others.append(f"w {w:g}: {kg_error(src.positions, np.stack([read_w(image) for image in images])):.3f}")
    original.REGULARIZER = chosen
    return (f"read: least squares KG {kg_error(src.positions, ls):6.3f} % (set-up {t1 - t0:5.3f} s, "
            f"{1e3 * (t2 - t1) / len(images):5.2f} ms/frame), bilinear KG {kg_error(src.positions, bilinear):6.3f} % "
            f"({1e3 * (t3 - t2) / len(images):5.2f} ms/frame); attachment {without} B + {len(data) - without} B corner places"
            + (f"; KG % by weight {', '.join(others)}" if others else ""))


def npz_sample(name: str, work: Path) -> list[str]:
    """A research sequence with --keep-connectivity (lossless): the read comparison and the GLB unpack time."""
    src_path = GLTF.parent / f"{name}.npz"
    src = load_animation(src_path)
    t_pack, log = gvb("pack", str(src_path), "-o", str(work / f"{name}.mkv"), "--keep-connectivity")
    size = next((line.split("image size ")[1].split(" ")[0] for line in log.splitlines() if "image size " in line), "?")
    t_unpack, _ = gvb("unpack", str(work / f"{name}.mkv"), "-o", str(work / f"{name}.glb"), "--format", "glb",
                      "--original-connectivity", "-q")
    return [f"{name:<34} --keep-connectivity: size {size:<9} {os.path.getsize(work / f'{name}.mkv'):>10} B  "
            f"pack {t_pack:5.1f} s  unpack glb {t_unpack:5.1f} s",
            f"{'':<34} {read_comparison(src, work / f'{name}.mkv')}"]


def one_sample(name: str, extra_args: list[str], work: Path, validator: Path | None, label: str) -> list[str]:
    src_path = GLTF / f"{name}.gltf"
    src = load_animation(src_path)
    rows = []
    base = work / f"{name}{label.replace(' ', '_')}"
    t_pack, log = gvb("pack", str(src_path), "-o", f"{base}-a.mkv", *extra_args)
    size = next((line.split("image size ")[1].split(" ")[0] for line in log.splitlines() if "image size " in line),
                "given")
    parts = next((line.split("gvb: ")[1] for line in log.splitlines() if " part" in line and "closed" in line), "?")
    t_unpack, _ = gvb("unpack", f"{base}-a.mkv", "-o", f"{base}-grid.glb", "--format", "glb", "-q")
    probes = sum("rate search: " in line and " gives " in line for line in log.splitlines())
    searched = f"  rate search {probes} passes" if probes else ""
    rows.append(f"{name + label:<34} default pack: size {size:<9} {parts:<24} "
                f"{os.path.getsize(f'{base}-a.mkv'):>10} B  pack {t_pack:5.1f} s  unpack glb {t_unpack:5.1f} s  "
                f"validator (errors/warnings) {validate(validator, Path(f'{base}-grid.glb'), work)}{searched}")
    t_pack, _ = gvb("pack", str(src_path), "-o", f"{base}-k.mkv", "--keep-connectivity", "-q", *extra_args)
    for fmt, out in (("glb", f"{base}-own.glb"), ("obj", f"{base}-own-obj"), ("usd", f"{base}-own.usda")):
        t_unpack, _ = gvb("unpack", f"{base}-k.mkv", "-o", out, "--format", fmt, "--original-connectivity", "-q")
        c = own_mesh_checks(src, load_animation(out))
        check = validate(validator, Path(out), work) if fmt == "glb" else ""
        rows.append(f"{'':<34} own mesh {fmt}: vertices {c['vertices']:<11} faces {c['faces']:<4} corner UVs "
                    f"{c['uv']:<5} materials {c['materials']:<4} KG {c['kg']:6.3f} %  unpack {t_unpack:5.1f} s"
                    + (f"  validator {check}" if check else ""))
        if Path(out).is_dir():
            shutil.rmtree(out)  # the OBJ frames: read, not kept
    rows.append(f"{'':<34} {read_comparison(src, Path(f'{base}-k.mkv'))}")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--validator", type=Path, default=Path("/tmp/node_modules/gltf-validator"))
    ap.add_argument("--extra", action="store_true", help="also at 257, and AnimatedMorphSphere with --param-frame 160")
    ap.add_argument("--only", choices=SAMPLES, help="only this sample's rows")
    ap.add_argument("--npz", action="store_true", help="also pcow and chickenCrossing with --keep-connectivity")
    ap.add_argument("--weights", default="", help="comma-separated regularizer weights the read also tries")
    args = ap.parse_args()
    WEIGHTS.extend(float(w) for w in args.weights.split(",") if w)
    validator = args.validator if args.validator.is_dir() and shutil.which("node") else None
    if not GLTF.is_dir():
        sys.exit(f"{GLTF} not found")
    runs = [(name, [], "") for name in SAMPLES] + [(name, LOSSY, " " + " ".join(LOSSY)) for name in SAMPLES]
    if args.extra:
        runs += [("RiggedFigure", ["--size", "257"], " --size 257"),
                 ("AnimatedMorphSphere", ["--size", "257"], " --size 257"),
                 ("AnimatedMorphSphere", ["--param-frame", "160"], " --param-frame 160")]
    runs = [r for r in runs if args.only in (None, r[0])]
    with tempfile.TemporaryDirectory(prefix="gvb-gltf-") as tmp:
        for name, extra, label in runs:
            for row in one_sample(name, extra, Path(tmp), validator, label):
                print(row, flush=True)
        for name in ("pcow", "chickenCrossing") if args.npz else ():
            for row in npz_sample(name, Path(tmp)):
                print(row, flush=True)


if __name__ == "__main__":
    main()
