"""The report's pictures: reconstructions coloured by their error, a geometry image and a P-frame residual."""

from __future__ import annotations

import numpy as np

from ..animation import Animation
from ..coding.predict import FrameSpec, predict
from ..coding.sequence import affine_regions, reference_maps
from ..pipeline import decode_codes, read_header, unpack
from .claims import families
from .measure import diagonal, vertex_errors
from .plots import images_chart, nearest, renders_chart
from .render import render, view_of
from .runs import Run

ERROR_CMAP = "viridis"
RESIDUAL_CMAP = "magma"


def decoded_meshes(path, frames: list[int]) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """({frame: vertices (M, 3)} of the chosen frames, faces (G, 3)) of a packed file."""
    decoded = unpack(path, frames=frames)
    return dict(zip(decoded.frames, decoded.positions)), decoded.faces


def pictured_runs(runs: list[Run], bpv: float) -> list[Run]:
    """The lowest- and highest-rate runs of the geometry video that is best near bpv (one if it has one)."""
    ok = [r for r in runs if r.kind == "video" and r.ok and r.file]
    lossy = families(ok, "video") or families(ok, "video", "all")
    if not lossy:
        return []
    # a codec coded at several rates (not one at its only setting, like exr-half), to show a low and a high rate
    rated = [f for f in lossy if sum(r.family == f for r in ok) >= 2] or lossy
    best = max(rated, key=lambda f: nearest(ok, f, bpv).summary()["psnr_mean"])
    mine = sorted((r for r in ok if r.family == best), key=lambda r: r.bpv)
    return [mine[0]] if len(mine) == 1 else [mine[0], mine[-1]]


def shown_frames(frames: list[int], worst: int) -> list[int]:
    """Two frames to picture: the middle evaluated frame and the given worst one (once if the same)."""
    return sorted({frames[len(frames) // 2], worst})


def renders(anim: Animation, runs: list[Run], frames: list[int], backend: str | None = None) -> bytes | None:
    """Original and reconstructions of frames, the reconstructions coloured by the distance of each
    vertex to the original surface (% of the frame's bounding-box diagonal), one scale for all."""
    if not runs:
        return None
    decoded = [decoded_meshes(r.file, frames) for r in runs]
    errors = {}
    for t in frames:
        diag = diagonal(anim.positions[t])
        for k, (verts, faces) in enumerate(decoded):
            errors[t, k] = 100 * vertex_errors(anim.positions[t], anim.faces, verts[t], faces) / diag
    clim = error_scale(list(errors.values()))
    rows = []
    for t in frames:
        view = view_of(anim.positions[t])
        row = [render(anim.positions[t], anim.faces, view, backend=backend)]
        row += [render(verts[t], faces, view, scalars=errors[t, k], cmap=ERROR_CMAP, clim=clim, backend=backend)
                for k, (verts, faces) in enumerate(decoded)]
        rows.append(row)
    titles = ["original"] + [f"{r.name} ({r.bpv:.2f})" for r in runs]
    return renders_chart(rows, titles, [anim.frame_label(t) for t in frames], ERROR_CMAP, clim,
                         "distance to the original surface (% of the diagonal)")


def error_scale(errors: list[np.ndarray]) -> tuple[float, float]:
    """(low, high) > 0 of a log colour scale for per-vertex errors: from the best picture's 2nd
    percentile to the worst one's 99.5th, at least a factor 10 apart."""
    high = max(float(np.percentile(e, 99.5)) for e in errors)
    low = min(float(np.percentile(e, 2)) for e in errors)
    high = high if high > 0 else 1.0
    return min(max(low, high * 1e-4), high / 10), high


def residual_run(runs: list[Run], preferred: list[Run]) -> Run | None:
    """A run to show a P-frame residual of: one with P-frames, the preferred ones first (the last of
    them first); else the first successful one in that order."""
    ok = [r for r in preferred[::-1] + runs if r.kind == "video" and r.ok and r.file]
    with_p = [r for r in ok if "P" in r.frame_types]
    return (with_p or ok or [None])[0]


def residual_images(run: Run) -> bytes | None:
    """The geometry image of a P-frame (XYZ as RGB), its difference from its reference frame and its
    affine-prediction residual (magnitudes in % of the sequence's bounding-box diagonal)."""
    sideband = read_header(run.file)
    types = sideband.frame_types
    if len(types) < 2:
        return None
    t = types.index("P") if "P" in types else 1
    r = sideband.coding.references[t][0] if types[t] == "P" else t - 1
    codes = dict(decode_codes(run.file, sideband, sorted({t, r})))
    q = sideband.quantization
    top = (1 << q.bits) - 1
    step = (np.asarray(q.bbox_max) - np.asarray(q.bbox_min)) / top  # model units per code
    diag = float(np.linalg.norm(np.asarray(q.bbox_max) - np.asarray(q.bbox_min)))

    def magnitude(delta: np.ndarray) -> np.ndarray:
        return 100 * np.linalg.norm(delta * step, axis=-1) / diag

    maps = [(f"|frame {t} - frame {r}|", magnitude(codes[t] - codes[r]))]
    if types[t] == "P":
        coding = sideband.coding
        spec = FrameSpec(t, "P", (r,))
        prediction = np.rint(predict(spec, {r: codes[r]}, reference_maps(sideband, t), coding.affine_bits,
                                     affine_regions(sideband)))
        maps.append((f"affine P residual of frame {t}", magnitude(codes[t] - prediction)))
    clim = (0.0, max(float(np.percentile(m, 99.5)) for _, m in maps) or 1e-9)
    return images_chart(np.clip(codes[t] / top, 0, 1), maps, f"{run.name}: geometry image of frame {t}",
                        RESIDUAL_CMAP, clim, "% of the bounding-box diagonal")
