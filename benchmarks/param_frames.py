"""`--param-frames K`: the interior map judged on one frame (K = 1, the default) or on K frames at once.

    PYTHONPATH=$PWD python benchmarks/param_frames.py [--k 8 ...] [--frames 8] [--only NAME] [--rounds 1]

Every row is a whole `gvb pack` (ffv1-lossless, the size gvb chooses), K = 1 and each K of --k
interleaved in each round:
- the glTF samples (AnimatedMorphSphere, RiggedFigure, MorphStressTest) with --keep-connectivity,
  unpacked with --original-connectivity to GLB: the KG error (Karni & Gotsman, % over all frames, on
  the input's own vertices; benchmarks/gltf_samples.py).
- pcow, horse-gallop: worst and mean remeshing PSNR over --frames evenly spaced frames
  (benchmarks/multipart.py's measure: symmetric RMS surface distance, PSNR on the bounding-box diagonal).
Each row also gives the chart's mean L2 stretch over all frames and its worst frame (gvb info's
figures), the file's bytes and the chart time pack reports (cut + parametrization).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

from common import SHARED
from gltf_samples import GLTF, gvb, own_mesh_checks
from multipart import measure

from geovideo_bridge.compare.measure import eval_frames
from geovideo_bridge.formats import load_animation
from geovideo_bridge.pipeline import file_info

OWN_MESH = ("AnimatedMorphSphere", "RiggedFigure", "MorphStressTest")  # the glTF samples: KG on their own mesh
INPUTS = {**{name: GLTF / f"{name}.gltf" for name in OWN_MESH}, "pcow": SHARED / "pcow.npz",
          "horse-gallop": SHARED / "horse-gallop"}


def one_run(name: str, k: int, work: Path, frames: int) -> str:
    src_path = INPUTS[name]
    out = work / f"{name}-k{k}.mkv"
    own = name in OWN_MESH
    _, log = gvb("pack", str(src_path), "-o", str(out), "-q", "--force", "--param-frames", str(k),
                 *(["--keep-connectivity"] if own else []))
    chart_s = float(re.search(r"chart ([0-9.]+) s", log).group(1))
    info = file_info(out)
    every = info["chart"]["stretch_all_frames"]
    src = load_animation(src_path)
    if own:
        glb = work / f"{name}-k{k}-own.glb"
        gvb("unpack", str(out), "-o", str(glb), "--format", "glb", "--original-connectivity", "-q", "--force")
        quality = f"KG {own_mesh_checks(src, load_animation(glb))['kg']:6.3f} %"
    else:
        s = measure(src, out, eval_frames(src.n_frames, frames))
        quality = f"PSNR worst {s['psnr_worst']:6.2f} dB mean {s['psnr_mean']:6.2f} dB"
    return (f"{name:<20} K={k:<3} size {info['image_size']:<4} {quality:<36} stretch all frames mean "
            f"{every['mean']:6.3f} worst {every['worst']:6.3f} (frame {every['worst_frame']:>3})  "
            f"{info['bytes']:>10} B  chart {chart_s:6.2f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, nargs="+", default=[8], help="the Ks compared with 1 (default 8)")
    ap.add_argument("--frames", type=int, default=8, help="frames whose remeshing PSNR is measured")
    ap.add_argument("--rounds", type=int, default=1, help="interleaved K = 1 / K rounds (chart time noise)")
    ap.add_argument("--only", choices=list(INPUTS), action="append", help="only these inputs")
    args = ap.parse_args()
    names = args.only or list(INPUTS)
    missing = [n for n in names if not INPUTS[n].exists()]
    if missing:
        sys.exit(f"not found: {', '.join(str(INPUTS[n]) for n in missing)}")
    with tempfile.TemporaryDirectory(prefix="gvb-param-frames-") as tmp:
        for name in names:
            for _ in range(args.rounds):
                for k in (1, *args.k):
                    print(one_run(name, k, Path(tmp), args.frames), flush=True)


if __name__ == "__main__":
    main()
