"""Rate control over modes and sizes (a preset with an ``[auto]`` table, such as wavelet-auto).

Each candidate, a preset of ``modes`` at an image side of ``sizes``, is packed into a temporary
file rate-searched to the same target and measured against the input itself (SurfaceMeasure: a
point-to-plane stand-in for gvb compare's symmetric surface distance, from the decoded images and
the uncoded ones) on every MEASURED-th frame of EVAL_RUNS whole GOPs spread evenly, as mean PSNR
less SLOPE dB per doubling of the bytes over the target (candidates land a few percent apart). The
best candidate's file becomes the output, an ordinary file of its preset whose sideband's
``codec.auto`` says what was chosen, with every trial's rate and PSNR.

Sizes: with ``--size`` only that one; else both modes at the side repair.choose_size gives (or a
given atlas's: gvb compare's chart), then the winner at the next size up where its PSNR is within
FLOOR_DB of that size's remeshing floor (the uncoded images': only a larger image lowers it), else
at the next size down, and on in that direction while it measures SIZE_MARGIN better. Without
``--bpv`` the first mode at the first size codes at the preset's step and its bytes are the
other candidates' target.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from ..coding import CODECS
from ..coding.temporal import segment_starts
from ..container.sideband import check, encode_sideband
from ..container.track import copy_with_sideband, open_gvb
from ..errors import GvbError
from ..gim.atlas import Atlas, atlas_sampling_matrix, single_atlas
from ..gim.gridmesh import chart_mask
from ..presets import load_preset
from .info import bits_per_vertex
from .unpack import decode_images

EVAL_RUNS = 3   # runs of consecutive frames measured per candidate
RUN = 16        # frames a run (wavelet-pb's GOP: each run decodes alone)
MEASURED = 4    # every MEASURED-th frame of the runs is measured
SLOPE = 5.0     # dB per doubling of the rate: how a candidate's PSNR is moved to the target's bytes
NOTE_BYTES = 160  # about what codec.auto adds to the sideband with three trials
SIZE_MARGIN = 0.75  # dB another image size must measure better by: the measure ranks sizes less surely
                   # than modes (pcow, 96 frames, at 0.5 / 1 bpv: 129 measured +0.32 / +0.13 dB over 257,
                   # gvb compare's PSNR -0.30 / -0.38)
FLOOR_DB = 3.0  # within this of the remeshing floor, a larger image is tried (else a smaller one)


@dataclass
class Trial:
    """One candidate packed: its preset and size, the PackResult, PSNR (dB, the vertex measure),
    score (PSNR moved to the target rate), seconds (pack and measure)."""

    preset: str
    size: int
    result: object
    psnr: float
    score: float
    seconds: float

    def figures(self) -> list:
        """[preset, size, bpv, PSNR dB] as the sideband keeps it."""
        return [self.preset, self.size, round(self.result.bpv, 3), round(self.psnr, 2)]


def eval_frames(n_frames: int) -> list[int]:
    """EVAL_RUNS runs of RUN consecutive frames at multiples of RUN, spread evenly (every frame
    of a short sequence)."""
    if n_frames <= EVAL_RUNS * RUN:
        return list(range(n_frames))
    runs = n_frames // RUN
    starts = sorted({int((i + 0.5) * runs / EVAL_RUNS) * RUN for i in range(EVAL_RUNS)})
    return [t for s in starts for t in range(s, min(s + RUN, n_frames))]


def image_normals(image: np.ndarray) -> np.ndarray:
    """(N, N, 3) unit normals of a geometry image (N, N, 3): the cross product of its row and
    column differences (zero where they vanish)."""
    n = np.cross(np.gradient(image, axis=1), np.gradient(image, axis=0))
    length = np.linalg.norm(n, axis=2, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


class SurfaceMeasure:
    """A cheap stand-in for the project's symmetric surface distance (metrics.surface_distance),
    from the images alone, both one-sided distances point to plane: each pixel is a known point of
    the input's surface, S @ x_t, so pixel -> input surface is n . (decoded - uncoded pixel) along
    the uncoded image's normal, over the chart pixels (the coding error); vertex -> decoded surface
    is n . (x - p) for the decoded pixel p nearest the vertex x, along the decoded image's normal
    there (the remeshing error and the coding error). The RMS is the larger of the two, PSNR
    against the frame's bounding-box diagonal, averaged over the frames (as compare.measure
    reports it). It reads 3-4 dB below compare's PSNR (horse-gallop) and ranks modes alike."""

    def __init__(self, atlas: Atlas, positions: np.ndarray, sampling=None):
        """sampling: the atlas's sampling matrix (N^2, V) if known (pack's)."""
        self.atlas, self.positions = atlas, positions
        self.sampling = atlas_sampling_matrix(atlas, positions.shape[1]) if sampling is None else sampling
        self.mask = chart_mask(atlas.size, atlas.rects)

    def psnr(self, images) -> float:
        """Mean PSNR (dB) of the decoded images {t: (N, N, 3) model units}."""
        n, out = self.atlas.size, []
        for t, image in images:
            x = self.positions[t]
            exact = (self.sampling @ x).reshape(n, n, 3)
            normals = image_normals(exact)
            a = np.einsum("ij,ij->i", normals[self.mask], (image - exact)[self.mask])
            pixels, pixel_normals = image[self.mask], image_normals(image)[self.mask]
            near = cKDTree(pixels).query(x)[1]
            b = np.einsum("ij,ij->i", pixel_normals[near], x - pixels[near])
            rms = max(float(np.sqrt(np.mean(a ** 2))), float(np.sqrt(np.mean(b ** 2))), 1e-300)
            out.append(20 * math.log10(float(np.linalg.norm(np.ptp(x, axis=0))) / rms))
        return float(np.mean(out))

    def floor(self, frames: list[int]) -> float:
        """The remeshing floor: psnr of the uncoded images of frames."""
        n = self.atlas.size
        return self.psnr((t, (self.sampling @ self.positions[t]).reshape(n, n, 3)) for t in frames)


def segment_count(preset: str, n_frames: int, size: int, overrides: dict) -> int:
    """How many temporal segments preset's transform cuts n_frames frames at size into (--segment
    from overrides, else the preset's; 1 for a preset without a transform)."""
    table = load_preset(preset).get("temporal")
    if not table:
        return 1
    return len(segment_starts(n_frames, size, overrides.get("segment") or int(table.get("segment", 0))))


def atlas_at(atlas: Atlas, size: int, levels: int | None) -> Atlas | None:
    """The atlas of one chart at another size (its boundary grid divides it), else None."""
    if levels is not None or len(atlas.charts) != 1 or atlas.rects[0][2] != atlas.size:
        return None
    chart = atlas.charts[0].chart
    return single_atlas(chart, size) if (size - 1) % chart.grid == 0 else None


def pack_auto(anim, out_path, settings: dict, pack: Callable, size: int | None, chart, levels: int | None,
              sidecar: bool, overrides: dict, say: Callable[[str], None], **options):
    """pipeline.pack for a preset with an [auto] table (see the module docstring): every
    candidate through pack(...) into a temporary folder beside out_path, the best one copied to
    out_path with its choice in the sideband; returns that PackResult (seconds: the chosen pack's,
    its rate_search plus every other candidate's pack and every measure)."""
    from .pack import sidecar_path, write_sidecar

    table = settings["auto"]
    modes = list(table.get("modes", ()))
    sizes = sorted(int(s) for s in table.get("sizes", ()))
    if not modes or not sizes:
        raise GvbError(f"preset {settings['name']}: [auto] needs modes and sizes")
    for m in modes:
        if "auto" in load_preset(m):
            raise GvbError(f"preset {settings['name']}: mode {m} chooses modes itself")
    out_path = Path(out_path)
    if not out_path.parent.is_dir():
        raise GvbError("the output folder does not exist", out_path.parent)
    t0 = time.perf_counter()
    target = overrides.get("bpv")
    trials: list[Trial] = []
    reserve = NOTE_BYTES * 8 / (anim.n_vertices * anim.n_frames)  # in bits per vertex
    with tempfile.TemporaryDirectory(prefix=".gvb-auto-", dir=out_path.parent) as tmp:
        measures: dict[int, SurfaceMeasure] = {}  # size -> the measure of its atlas
        reuse: dict = {}  # what one candidate's pack leaves for the next (the prepared input, the latest size's codes)
        state = {"atlas": None, "frames": None}  # the first trial's atlas (reused at other sizes), measured frames

        def trial(mode: str, n: int | None) -> Trial | None:
            """Pack and measure mode at size n (None: pack's own choice; the first trial only)."""
            nonlocal target
            given = chart
            if state["atlas"] is not None:
                given = state["atlas"] if state["atlas"].size == n else atlas_at(state["atlas"], n, levels)
                if given is None and chart is not None:
                    say(f"auto: {mode} at {n}: skipped (the chart given does not serve that size)")
                    return None
            t = time.perf_counter()
            path = Path(tmp) / f"{mode}-{n}.mkv"
            # the note in the sideband (codec.auto, about NOTE_BYTES) is counted out of the target
            more = {k: v for k, v in overrides.items()  # --segment, --components: the transform's only
                    if k not in ("segment", "components") or "temporal" in load_preset(mode)}
            if target is not None:
                more["bpv"] = target - reserve
            try:
                result = pack(anim, path, preset=mode, size=n, chart=given, levels=levels, overrides=more,
                              say=lambda m: say(f"  [{mode} {n or 'auto'}] {m}"), reuse=reuse, **options)
            except GvbError as err:
                if not trials:
                    raise
                say(f"auto: {mode} at {n}: failed ({err})")
                return None
            n = result.atlas.size
            if state["atlas"] is None:
                state["atlas"] = result.atlas
                state["frames"] = eval_frames(result.prepared.anim.n_frames)
                state["frames_total"] = result.prepared.anim.n_frames
            if target is None:  # no --bpv: the first candidate's rate (and note) is everyone's target
                target = result.bpv + reserve
            positions = result.prepared.anim.positions
            if n not in measures:
                measures[n] = SurfaceMeasure(result.atlas, positions, result.sampling)
            psnr = measures[n].psnr(
                decode_images(open_gvb(path), result.sideband, state["frames"][::MEASURED]))
            score = psnr - SLOPE * math.log2((result.bpv + reserve) / target)
            out = Trial(mode, n, result, psnr, score, time.perf_counter() - t)
            say(f"auto: {mode} at {n}x{n}: {result.bpv:.3f} bpv, {psnr:.2f} dB at the vertices "
                f"({len(state['frames'][::MEASURED])} frames; {score:.2f} at {target:.3g} bpv), {out.seconds:.1f} s")
            trials.append(out)
            return out

        # without --size: the given atlas's side, or repair.choose_size's (pack's own)
        trial(modes[0], size if size is not None or not isinstance(chart, Atlas) else chart.size)
        first = trials[0].size
        for mode in modes[1:]:
            trial(mode, first)
        mixed = table.get("mixed")  # with several temporal segments, each segment its own mode as well
        if mixed and segment_count(mixed, state["frames_total"], first, overrides) > 1:
            trial(mixed, first)
        best = max(trials, key=lambda r: r.score)
        if size is None:
            floor = measures[best.size].floor(
                state["frames"][::MEASURED])
            up = best.psnr > floor - FLOOR_DB
            say(f"auto: {best.preset} at {first}: {best.psnr:.2f} dB, the {first}x{first} remeshing floor "
                f"{floor:.2f} dB: {'larger' if up else 'smaller'} images may measure better")
            rest = [s for s in sizes if s > first] if up else [s for s in sizes if s < first][::-1]
            if not rest:
                say(f"auto: {first} is the {'largest' if up else 'smallest'} size")
            for n in rest:
                got = trial(best.preset, n)
                if got is None or got.score <= best.score + SIZE_MARGIN:
                    break
                best = got
        why = ("best measured at the target rate: "
               + "; ".join(f"{r.preset} {r.size}: {r.psnr:.2f} dB at {r.result.bpv:.3f} bpv" for r in trials))
        say(f"auto: chose {best.preset} at {best.size}x{best.size} ({why})")
        result = best.result
        sb = result.sideband
        note = {"by": settings["name"], "chose": best.preset, "size": best.size, "target_bpv": round(float(target), 4),
                "trials": [r.figures() for r in trials]}
        sb = check(replace(sb, codec=replace(sb.codec, auto=note)), out_path, CODECS)
        copy_with_sideband(best.result.path, out_path, encode_sideband(sb, out_path))
    if sidecar:
        write_sidecar(sb, sidecar_path(out_path))
    nbytes = out_path.stat().st_size
    total = time.perf_counter() - t0
    own = sum(result.seconds.values())
    seconds = {**result.seconds, "rate_search": result.seconds["rate_search"] + max(total - own, 0.0)}
    return replace(result, path=out_path, bytes=nbytes, bpv=bits_per_vertex(nbytes, sb),
                   sideband=sb, seconds=seconds)
