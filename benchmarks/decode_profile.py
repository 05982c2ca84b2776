"""Where `gvb unpack --format npz` spends its time, stage by stage, for one or more checkouts.

    python benchmarks/decode_profile.py FILE.mkv [FILE.mkv ...]                  # this checkout
    python benchmarks/decode_profile.py FILE.mkv --tree /path/to/old --tree .    # before/after

Each stage runs on its own, one thread, over every frame of the file, with the package's own
functions (so the same script measures any checkout):

- imports: a fresh interpreter importing what `gvb unpack --format npz` imports, minus one that
  imports numpy only;
- decode: the codec's decode of every stored frame (a frame codec's blocks; a stream codec's
  samples from ffmpeg's pipe, to code units as float64; a temporal transform's segments: the mean
  and basis images, then every frame's product, without its forked child);
- inverse prediction: the rounded affine prediction of every P/B frame from its references, plus
  the decoded residual (0 for a temporal transform);
- dequantize: clip to the code range and map to model units (float64);
- seam closing: every seam group set to its mean;
- mesh output: the grid mesh's vertices of every frame, stacked and written as npz (float32);
- fused (one step): where the checkout has it (gim/seams.py closed_vertices), dequantization,
  seam closing and the mesh's vertices in one step per frame, from the codes (what unpack runs
  instead of the three stages before; "-" where it does not).

Stage times are CPU seconds (time.process_time: the machine is shared, wall time is noisier), the
median of --repeat passes. Then the whole command (a fresh interpreter: `gvb unpack FILE -o OUT.npz
--format npz -q`, and at each of --levels): median wall seconds, frames/s and CPU seconds (all
threads and ffmpeg), the trees interleaved; for a file of a stream codec also the bundled ffmpeg
alone decoding it to null, in the same rounds.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

STAGES = ("imports", "decode", "inverse prediction", "dequantize", "seam closing", "mesh output",
          "fused (one step)")

# what `gvb unpack --format npz` imports before it decodes (cli, the unpack pipeline, the writers)
IMPORTS = ("import geovideo_bridge.cli, geovideo_bridge.pipeline.unpack, geovideo_bridge.formats.npz; "
           "from geovideo_bridge.formats import write_animation; from geovideo_bridge.pipeline import iter_unpack")


def import_seconds() -> float:
    """CPU seconds to import the unpack command's modules in a fresh interpreter, beyond numpy's."""
    def wall(code: str) -> float:  # CPU seconds of the interpreter
        c0 = _children_cpu()
        subprocess.run([sys.executable, "-P", "-c", code], check=True, env=os.environ.copy())
        return _children_cpu() - c0

    base = wall("import numpy")
    return max(wall("import numpy; " + IMPORTS) - base, 0.0)


def inverse_prediction(payloads: list, sb, out: dict[str, float]) -> dict:
    """{frame: codes} from the decoded payloads in coding order (P/B frames: the rounded affine
    prediction plus the residual); its CPU seconds in out["inverse prediction"]."""
    import numpy as np

    from geovideo_bridge.coding.predict import FrameSpec, predict

    order, types, coding = sb.coding.order, sb.frame_types, sb.coding
    t0 = time.process_time()
    recon: dict = {}
    for f, payload in zip(order, payloads):
        if types[f] != "I":
            spec = FrameSpec(f, types[f], tuple(coding.references[f]))
            maps = [coding.transforms[f][12 * k:12 * (k + 1)] for k in range(len(spec.refs))]
            payload = np.rint(predict(spec, recon, maps, coding.affine_bits)) + payload
        recon[f] = payload  # every frame kept: the stage's memory is not the point here
    out["inverse prediction"] = time.process_time() - t0
    return recon


def stage_seconds(path: str, out_dir: str) -> dict[str, float]:
    """One single-threaded pass of each stage over every frame of the file at path."""
    import numpy as np

    from geovideo_bridge.coding import codec_of
    from geovideo_bridge.coding.codec import FrameCodec, RESIDUAL_OFFSET
    from geovideo_bridge.formats.npz import write_npz
    from geovideo_bridge.gim.quantize import dequantize
    from geovideo_bridge.gim.seams import seam_closer
    from geovideo_bridge.pipeline.unpack import file_grid_mesh, open_packed

    file, sb = open_packed(path)
    codec = codec_of(sb.codec, file.path)
    size, order, types = sb.image.size, sb.coding.order, sb.frame_types
    out: dict[str, float] = {}

    t0 = time.process_time()
    if sb.temporal is not None:  # the temporal transform: its frames come out whole (mean + products)
        from geovideo_bridge import forked
        from geovideo_bridge.coding import temporal

        forked.ENABLED = False  # this process's CPU is the stage's (no forked child)
        recon = dict(temporal.decode(codec, file.track, sb, path))
        out["decode"] = time.process_time() - t0
        out["inverse prediction"] = 0.0  # (none: the bases' products are in decode)
        payloads = None
    elif isinstance(codec, FrameCodec):
        payloads = [codec.decode(b, size, types[f] != "I", path) for f, b in zip(order, file.track.blocks(0, None))]
    else:
        payloads = [codec.from_samples(x, size).astype(np.float64, order="C") - (0 if types[f] == "I" else RESIDUAL_OFFSET)
                    for f, x in zip(order, file.track.samples(0, None, codec.pix_fmt, *codec.picture(size)))]
    if payloads is not None:
        out["decode"] = time.process_time() - t0
        recon = inverse_prediction(payloads, sb, out)
    codes = [recon[t] for t in range(sb.frames)]
    del payloads, recon

    q = sb.quantization
    top = (1 << q.bits) - 1
    grid = file_grid_mesh(sb)
    out["fused (one step)"] = float("nan")
    try:
        from geovideo_bridge.gim.seams import closed_vertices
    except ImportError:
        pass
    else:
        read = closed_vertices(sb.seams.groups, grid.vertex_pixels, q.bbox_min, q.bbox_max, q.bits)
        t0 = time.process_time()
        for c in codes:
            read(c)
        out["fused (one step)"] = time.process_time() - t0
    t0 = time.process_time()
    images = [dequantize(np.clip(c, 0, top), q.bbox_min, q.bbox_max, q.bits) for c in codes]
    out["dequantize"] = time.process_time() - t0
    del codes

    close = seam_closer(sb.seams.groups)
    t0 = time.process_time()
    images = [close(image) for image in images]
    out["seam closing"] = time.process_time() - t0

    t0 = time.process_time()
    positions = np.stack([image.reshape(-1, 3)[grid.vertex_pixels] for image in images])
    write_npz(Path(out_dir) / "stages.npz", grid.faces, positions, grid.uv, grid.faces_uv, sb.fps)
    out["mesh output"] = time.process_time() - t0
    return out


def command_seconds(tree: Path, path: str, out: str, level: int = 0) -> tuple[float, float]:
    """(wall seconds, CPU seconds of all its threads) of `gvb unpack path -o out --format npz
    --level level`."""
    code = "import sys; from geovideo_bridge.cli import main; sys.exit(main())"  # as the console script runs
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0, c0 = time.perf_counter(), _children_cpu()
    subprocess.run([sys.executable, "-P", "-c", code, "unpack", path, "-o", out, "--format", "npz", "-q", "--force",
                    "--level", str(level)], env=env, check=True, capture_output=True)
    return time.perf_counter() - t0, _children_cpu() - c0


def ffmpeg_seconds(path: str) -> tuple[float, float]:
    """(wall, CPU) seconds of the bundled ffmpeg alone decoding the file's video track to null."""
    import imageio_ffmpeg

    t0, c0 = time.perf_counter(), _children_cpu()
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-i", path, "-f", "null",
                    "-"], check=True)
    return time.perf_counter() - t0, _children_cpu() - c0


def _children_cpu() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def child(path: str, out_dir: str) -> None:
    """The stage pass in this interpreter, printed as one line of seconds (imports first)."""
    stages = {"imports": import_seconds(), **stage_seconds(path, out_dir)}
    print(" ".join(f"{stages[s]:.4f}" for s in STAGES))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+")
    ap.add_argument("--tree", action="append", type=Path, help="checkout to profile (repeatable; default this one)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--levels", type=int, nargs="*", default=[], help="also time the whole command at these levels")
    ap.add_argument("--no-stages", action="store_true", help="time the whole commands only")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        with tempfile.TemporaryDirectory() as tmp:
            child(args.files[0], tmp)
        return 0
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    print(f"# {os.cpu_count()} cores, Python {sys.version.split()[0]}, median of {args.repeat}; seconds")
    print("# trees: " + ", ".join(f"[{k}] {t}" for k, t in enumerate(trees)))
    with tempfile.TemporaryDirectory() as tmp:
        for path in args.files:
            from geovideo_bridge.pipeline.unpack import read_header

            sb = read_header(path)
            stages = [[] for _ in trees]
            levels = [0] + [v for v in args.levels if v != 0]
            whole = {(v, k): [] for v in levels for k in range(len(trees))}
            stream = sb.codec.name not in ("wavelet", "j2k", "exr")
            ffmpeg = []
            for _ in range(args.repeat):
                for k, tree in enumerate(trees):
                    env = {**os.environ, "PYTHONPATH": str(tree)}
                    if not args.no_stages:
                        line = subprocess.run([sys.executable, "-P", str(Path(__file__).resolve()), path, "--child"],
                                              env=env, check=True, capture_output=True, text=True).stdout
                        stages[k].append([float(x) for x in line.split()])
                    for v in levels:
                        whole[(v, k)].append(command_seconds(tree, path, f"{tmp}/out-{k}.npz", v))
                    if stream:
                        ffmpeg.append(ffmpeg_seconds(path))
            name = f"{Path(path).name} ({sb.codec.preset or sb.codec.name}, {sb.frames} frames, {sb.image.size})"
            print(name)
            for s, stage in enumerate(STAGES if not args.no_stages else ()):
                meds = [statistics.median(r[s] for r in stages[k]) for k in range(len(trees))]
                print(f"  {stage:<20}" + "  ".join(
                    ("   -  " if m != m else f"[{k}] {m:6.3f}") + ("" if k == 0 or m != m or meds[0] != meds[0]
                                                                 else f" {m / max(meds[0], 1e-9):5.2f}x")
                    for k, m in enumerate(meds)))
            for v in levels:
                meds = [statistics.median(w for w, _ in whole[(v, k)]) for k in range(len(trees))]
                cpu = [statistics.median(c for _, c in whole[(v, k)]) for k in range(len(trees))]
                label = "whole command" + (f" -l {v}" if v else "")
                print(f"  {label:<20}" + "  ".join(
                    f"[{k}] {m:6.3f} {sb.frames / m:6.1f} f/s cpu {cpu[k]:5.2f}" + ("" if k == 0 else f" {m / meds[0]:5.2f}x")
                    for k, m in enumerate(meds)), flush=True)
            if ffmpeg:
                m, c = statistics.median(w for w, _ in ffmpeg), statistics.median(c for _, c in ffmpeg)
                print(f"  {'ffmpeg alone, null':<20}    {m:6.3f} {sb.frames / m:6.1f} f/s cpu {c:5.2f} (the bundled binary, "
                      "interleaved with the unpacks)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
