"""Whole `gvb` commands as a user runs them, timed for one or more checkouts in the same run.

    python benchmarks/commands.py                                   # this checkout
    python benchmarks/commands.py --tree /path/to/old --tree .      # before/after, interleaved

Every command runs in a fresh interpreter (imports included), `--repeat` times per tree, the trees
interleaved so machine noise hits them alike; the median wall time is printed with frames/s, the
median CPU time (user + system, all threads; less sensitive to other work on the machine than the
wall time) and, for two or more trees, the ratio of each tree's wall time to the first one's. A chart is computed once
per input and tree and passed to every pack with --chart, as a user coding one
sequence many ways does, at --size (gvb pack chooses a size itself when it is not given; one chart per tree: chart files need not be readable across versions). Inputs: pcow, horse-gallop and crane from ../shared/data (skipped when absent)
and the bundled sphere sample. The files each tree writes are compared byte for byte. The
`ffmpeg -f null` row times the bundled ffmpeg alone decoding the x265 file (what an x265 unpack
is measured against, in the same run); --unpack-only times the unpacks alone. The trees' bytecode is
cached in a temporary folder (PYCACHE), as an installed package's is, whatever PYTHONDONTWRITEBYTECODE says.

    python benchmarks/commands.py --tree /work/main --tree . --only pcow crane --packs bpv --rate-log

--packs runs only the packs whose label holds one of the words (no unpacks); --rate-log prints, per
tree, what the last run of each --bpv pack said of its rate search (passes over the whole
sequence, probes on a sample, the bits per vertex it landed on, its time split).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the trees' bytecode is cached here (outside the trees), as an installed package has its own: where
# PYTHONDONTWRITEBYTECODE is set, every command would otherwise compile the package again (0.1-0.2 s)
PYCACHE = str(Path(tempfile.gettempdir()) / "gvb-commands-pycache")
SHARED = ROOT.parent / "shared" / "data"

# (label, input name, command template); {in} input, {chart} its chart, {out} an output path
PACKS = [
    ("pack ffv1-lossless", "gvb pack {in} --chart {chart} --size {size} -p ffv1-lossless -o {out}.mkv"),
    ("pack wavelet --bpv 4", "gvb pack {in} --chart {chart} --size {size} -p wavelet --bpv 4 -o {out}.mkv"),
    ("pack wavelet-pb --bpv 2", "gvb pack {in} --chart {chart} --size {size} -p wavelet-pb --bpv 2 -o {out}.mkv"),
    ("pack x265-crf --bpv 2", "gvb pack {in} --chart {chart} --size {size} -p x265-crf --bpv 2 -o {out}.mkv"),
]
# run on the file the pack of the same preset wrote
UNPACKS = [
    ("unpack npz", "pack wavelet --bpv 4", "gvb unpack {file} -o {out}.npz --format npz"),
    ("unpack npz --level 1", "pack wavelet --bpv 4", "gvb unpack {file} -o {out}.npz --format npz --level 1"),
    ("unpack npz", "pack wavelet-pb --bpv 2", "gvb unpack {file} -o {out}.npz --format npz"),
    ("unpack npz --level 1", "pack wavelet-pb --bpv 2", "gvb unpack {file} -o {out}.npz --format npz --level 1"),
    ("unpack npz --level 2", "pack wavelet-pb --bpv 2", "gvb unpack {file} -o {out}.npz --format npz --level 2"),
    ("unpack npz", "pack x265-crf --bpv 2", "gvb unpack {file} -o {out}.npz --format npz"),
    ("unpack npz --level 1", "pack x265-crf --bpv 2", "gvb unpack {file} -o {out}.npz --format npz --level 1"),
    ("ffmpeg -f null (no gvb)", "pack x265-crf --bpv 2", "ffmpeg -i {file} -f null -"),
    ("unpack npz", "pack ffv1-lossless", "gvb unpack {file} -o {out}.npz --format npz"),
    ("unpack --frames 10:12", "pack wavelet-pb --bpv 2", "gvb unpack {file} -o {out}.npz --format npz --frames 10:12"),
    ("info", "pack wavelet-pb --bpv 2", "gvb info {file}"),
]


def inputs() -> list[tuple[str, str]]:
    found = [("sphere", str(ROOT / "samples" / "sphere.npz"))]
    for name, rel in (("pcow", "pcow.npz"), ("horse-gallop", "horse-gallop"), ("crane", "crane.npz")):
        if (SHARED / rel).exists():
            found.append((name, str(SHARED / rel)))
    return found


def rate_log(text: str) -> str:
    """What a pack's log says of its rate search: passes over the whole sequence (probes that
    "give" bytes, the final pass and its correction), probes on a sample, the bits per vertex it
    landed on and its time split (trees that print one)."""
    full = sum(text.count(k) for k in (" gives ", "final pass at", "corrected to"))
    sample = text.count("is estimated at")
    bpv = re.search(r"([\d.]+) bits per vertex", text)
    split = re.search(r"time: (.*)", text)
    return (f"{full} passes, {sample} sample probes, {bpv.group(1) if bpv else '?'} bpv"
            + (f"; {split.group(1)}" if split else ""))


def cpu_of_children() -> float:
    """User + system CPU seconds of the finished child processes so far."""
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def run(tree: Path, command: str, cpu: list | None = None, log: list | None = None) -> float:
    """Wall seconds of one `gvb ...` command run with tree's package first on the path (or of the
    bundled ffmpeg alone, for an `ffmpeg ...` command: the same for every tree); cpu receives its
    CPU seconds; with log, the command runs without -q and log receives its stdout and stderr."""
    argv = command.split()
    if argv[0] == "ffmpeg":
        import imageio_ffmpeg

        t0, c0 = time.perf_counter(), cpu_of_children()
        subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", *argv[1:]], check=True)
        if cpu is not None:
            cpu.append(cpu_of_children() - c0)
        return time.perf_counter() - t0
    assert argv[0] == "gvb"
    # main() as the `gvb` console script calls it (argv from sys.argv: a successful unpack then ends
    # the process itself, cli._exit_now)
    code = "import sys; from geovideo_bridge.cli import main; sys.exit(main())"
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONPYCACHEPREFIX": PYCACHE}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    t0, c0 = time.perf_counter(), cpu_of_children()
    quiet = ["-q"] if argv[1] in ("pack", "unpack") and log is None else []
    # -P: the working folder does not go before PYTHONPATH, so the tree's package is the one imported
    proc = subprocess.run([sys.executable, "-P", "-c", code, *argv[1:], *quiet], env=env, capture_output=True,
                          text=True)
    seconds = time.perf_counter() - t0
    if cpu is not None:
        cpu.append(cpu_of_children() - c0)
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: {command} failed: {proc.stderr.strip().splitlines()[-1:]}")
    if log is not None:
        log.append(proc.stdout + proc.stderr)
    return seconds


def digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", action="append", type=Path, help="checkout to time (repeatable; default this one)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--size", type=int, default=257)
    ap.add_argument("--only", nargs="*", help="input names to run (sphere, pcow, horse-gallop, crane)")
    ap.add_argument("--unpack-only", action="store_true",
                    help="time the unpacks only (each pack runs once per tree, to make their files)")
    ap.add_argument("--packs", nargs="*", help="pack labels to run (substrings, e.g. 'wavelet --bpv'); no unpacks")
    ap.add_argument("--rate-log", action="store_true",
                    help="packs log their rate search: passes, sample probes, bpv and time split per tree")
    args = ap.parse_args()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    print(f"# {os.cpu_count()} cores, Python {sys.version.split()[0]}, size {args.size}, median of {args.repeat}")
    print("# trees: " + ", ".join(f"[{k}] {t}" for k, t in enumerate(trees)))
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in inputs():
            if args.only and name not in args.only:
                continue
            from geovideo_bridge.formats import load_animation

            frames = load_animation(path).n_frames
            charts = [f"{tmp}/{name}-chart-{k}.npz" for k in range(len(trees))]
            for tree, chart in zip(trees, charts):
                run(tree, f"gvb chart {path} --size {args.size} -o {chart}")
            written: dict[tuple[int, str], str] = {}
            jobs = [(label, cmd, None) for label, cmd in PACKS] + [(label, cmd, src) for label, src, cmd in UNPACKS]
            if args.packs is not None:
                jobs = [j for j in jobs if j[2] is None and any(p in j[0] for p in args.packs)]
            for label, cmd, src in jobs:
                times: list[list[float]] = [[] for _ in trees]
                cpus: list[list[float]] = [[] for _ in trees]
                logs: list[list[str]] = [[] for _ in trees]
                for r in range(1 if src is None and args.unpack_only else args.repeat):
                    for k, tree in enumerate(trees):
                        out = f"{tmp}/{name}-{k}-{abs(hash((label, src))) % 10**8}-{r}"
                        file = written.get((k, src or ""), "")
                        log = logs[k] if args.rate_log and src is None and "--bpv" in cmd else None
                        times[k].append(run(tree, cmd.format(**{"in": path, "chart": charts[k], "out": out, "size": args.size,
                                                                "file": file}), cpus[k], log))
                        if src is None:
                            written[(k, label)] = out + ".mkv"
                medians = [statistics.median(t) for t in times]
                what = label if src is None else f"{label} ({src.split()[1]})"
                same = ""
                if src is None and len(trees) > 1:
                    hashes = {digest(written[(k, label)]) for k in range(len(trees))}
                    same = "  files identical" if len(hashes) == 1 else "  FILES DIFFER"
                cpu = [statistics.median(c) for c in cpus]
                cells = "  ".join(f"[{k}] {m:6.2f} s {frames / m:6.1f} f/s cpu {cpu[k]:5.2f} s"
                                  + ("" if k == 0 else f" {m / medians[0]:5.2f}x") for k, m in enumerate(medians))
                if src is None and args.unpack_only:
                    cells = "(one run each, not timed)"
                print(f"{name:<13} {what:<40} {cells}{same}", flush=True)
                for k, texts in enumerate(logs):
                    if texts:
                        print(f"{'':<13} [{k}] {rate_log(texts[-1])}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
