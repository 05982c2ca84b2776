"""Save a chart to .npz and load it back, refusing an animation it was not computed for."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..animation import Animation
from ..atomic import AtomicOutput
from ..errors import GvbError
from .boundary import Segment
from .chart import Chart

CHART_FORMAT, CHART_VERSION = "gvb-chart", 1


def fingerprint(anim: Animation) -> dict:
    """What a chart depends on: the connectivity exactly, and a digest of the frames."""
    return {
        "vertices": anim.n_vertices,
        "faces": anim.n_faces,
        "frames": anim.n_frames,
        "faces_sha256": hashlib.sha256(np.ascontiguousarray(anim.faces, dtype="<i8").tobytes()).hexdigest(),
        "positions_sha256": hashlib.sha256(np.ascontiguousarray(anim.positions, dtype="<f4").tobytes()).hexdigest(),
        "source": str(anim.source),
    }


def save_chart(chart: Chart, anim: Animation, path, weld: float | None = None) -> None:
    """Write chart (computed for anim) to path as an .npz (no pickles). weld: the relative weld
    tolerance anim was welded with before charting (None: not welded), recorded in the header."""
    segs = chart.segments
    lift = chart.lift.tocsr()
    arrays = {
        "header": np.array(json.dumps({"format": CHART_FORMAT, "version": CHART_VERSION, "grid": chart.grid,
                                       "info": chart.info, "animation": fingerprint(anim),
                                       "weld": weld})),
        "faces": chart.faces, "uv": chart.uv, "loop": chart.loop,
        "lift_data": lift.data, "lift_indices": lift.indices, "lift_indptr": lift.indptr,
        "lift_shape": np.array(lift.shape),
        "seg_ints": np.array([[s.loop_start, s.n_edges, s.kind == "cut", s.mate, s.start, s.length] for s in segs]),
        "seg_length3d": np.array([s.length3d for s in segs]),
        "seg_vertices": np.concatenate([s.vertices for s in segs]),
        "seg_t": np.concatenate([s.t for s in segs]),
    }
    with AtomicOutput(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)


def chart_weld(path) -> float | None:
    """The relative weld tolerance a chart file's mesh was welded with (None: not welded, or not said)."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            weld = json.loads(str(z["header"])).get("weld")
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError, AttributeError) as err:
        raise GvbError(f"not a readable gvb chart file ({type(err).__name__}: {err})", path) from None
    return float(weld) if isinstance(weld, (int, float)) and not isinstance(weld, bool) else None


def load_chart(path, anim: Animation | None = None) -> Chart:
    """Read a chart; with anim, GvbError unless it was computed for the same connectivity."""
    path = Path(path)
    if not path.is_file():
        raise GvbError("no such chart file", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        header = json.loads(str(d["header"]))
        if header.get("format") != CHART_FORMAT:
            raise GvbError("not a gvb chart file", path)
        if header.get("version", 0) > CHART_VERSION:
            raise GvbError(f"chart format version {header['version']} is newer than this gvb ({CHART_VERSION})", path)
        lift = sp.csr_matrix((d["lift_data"], d["lift_indices"], d["lift_indptr"]), shape=tuple(d["lift_shape"]))
        segments, offset = [], 0
        for (start_idx, n_edges, is_cut, mate, start, length), l3 in zip(d["seg_ints"].tolist(), d["seg_length3d"]):
            verts = d["seg_vertices"][offset:offset + n_edges + 1]
            t = d["seg_t"][offset:offset + n_edges + 1]
            offset += n_edges + 1
            segments.append(Segment(loop_start=start_idx, n_edges=n_edges, vertices=verts, t=t,
                                    kind="cut" if is_cut else "border", mate=mate, length3d=float(l3),
                                    start=start, length=length))
        chart = Chart(grid=int(header["grid"]), faces=d["faces"].astype(np.int64), lift=lift, uv=d["uv"],
                      loop=d["loop"].astype(np.int64), segments=segments, info=header["info"])
    except GvbError:
        raise
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as err:
        raise GvbError(f"not a readable gvb chart file ({type(err).__name__}: {err})", path) from None
    if anim is not None:
        mine, theirs = fingerprint(anim), header["animation"]
        for key in ("vertices", "faces", "faces_sha256"):
            if mine[key] != theirs.get(key):
                raise GvbError(f"chart was computed for another mesh ({theirs.get('source')}: "
                               f"{theirs.get('vertices')} vertices, {theirs.get('faces')} faces, different "
                               f"{'connectivity' if key == 'faces_sha256' else key}"
                               + (f", welded at {header['weld']:g}" if header.get("weld") is not None else ", not welded")
                               + "); recompute it with gvb chart (same --weld-tolerance / --no-weld as pack)",
                               path)
        if lift.shape[1] != anim.n_vertices or chart.faces.max() >= lift.shape[0]:
            raise GvbError("chart arrays do not agree with each other", path)
    return chart
