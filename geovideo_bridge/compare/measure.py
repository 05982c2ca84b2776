"""Error figures of decoded meshes against the original animation, on a fixed subset of frames."""

from __future__ import annotations

from typing import Iterable

import numpy as np

from ..animation import Animation
from ..metrics import surface_distance, surface_samples


def eval_frames(n_frames: int, k: int) -> list[int]:
    """k evenly spaced frame indices of 0..n_frames-1, first and last included (all frames if k >= n_frames)."""
    return np.unique(np.linspace(0, n_frames - 1, min(n_frames, max(1, k))).round().astype(int)).tolist()


def frame_errors(anim: Animation, frames: list[int], meshes: Iterable[tuple[np.ndarray, np.ndarray]]) -> dict:
    """Per evaluated frame: symmetric surface distance of the decoded mesh to the original.

    meshes: one (vertices (M, 3), faces (G, 3)) per entry of frames.
    Returns lists psnr (dB), rms_pct and hausdorff_pct (% of the original's bounding-box diagonal).
    """
    out = {"psnr": [], "rms_pct": [], "hausdorff_pct": []}
    for t, (verts, faces) in zip(frames, meshes, strict=True):
        flat = surface_area(verts, faces) <= 1e-9 * surface_area(anim.positions[t], anim.faces)
        measure = collapsed_distance if flat else surface_distance  # pymeshlab cannot sample a surface of no area
        e = measure(anim.positions[t], anim.faces, verts, faces)
        out["psnr"].append(e["psnr"])
        out["rms_pct"].append(100 * e["rms_rel"])
        out["hausdorff_pct"].append(100 * e["hausdorff_rel"])
    return out


def surface_area(verts: np.ndarray, faces: np.ndarray) -> float:
    """Total area of the triangles (F, 3) over verts (V, 3)."""
    tri = np.asarray(verts, np.float64)[faces]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def collapsed_distance(orig_verts: np.ndarray, orig_faces: np.ndarray, verts: np.ndarray, faces: np.ndarray,
                       samples: int = 20000) -> dict:
    """surface_distance's figures for a reconstruction without area (a codec collapsed it onto points or
    lines), where surface sampling is impossible: the original's surface samples to the nearest
    reconstructed vertex, and every reconstructed vertex to the original surface."""
    from scipy.spatial import cKDTree

    ab = cKDTree(verts).query(surface_samples(orig_verts, orig_faces, samples))[0]
    ba = vertex_errors(orig_verts, orig_faces, verts, faces)
    rms = max(float(np.sqrt(np.mean(ab ** 2))), float(np.sqrt(np.mean(ba ** 2))))
    diag = diagonal(orig_verts[np.unique(orig_faces)])
    hd = max(float(ab.max()), float(ba.max()))
    return {"rms": rms, "hausdorff": hd, "rms_rel": rms / diag, "hausdorff_rel": hd / diag,
            "psnr": float(20 * np.log10(diag / rms)), "diagonal": diag}


def summarize(frames: list[int], errors: dict) -> dict:
    """Mean and worst frame of frame_errors' lists; PSNR is inf where a frame is exact."""
    psnr = np.asarray(errors["psnr"], dtype=np.float64)
    worst = int(np.argmin(psnr))
    return {"psnr_mean": float(psnr.mean()), "psnr_worst": float(psnr[worst]), "worst_frame": frames[worst],
            "rms_pct_mean": float(np.mean(errors["rms_pct"])), "rms_pct_worst": float(np.max(errors["rms_pct"])),
            "hausdorff_pct_mean": float(np.mean(errors["hausdorff_pct"])),
            "hausdorff_pct_worst": float(np.max(errors["hausdorff_pct"]))}


def vertex_errors(orig_verts: np.ndarray, orig_faces: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(M,) distance in model units from every vertex of (verts (M, 3), faces) to the original surface."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(verts, np.float64), np.asarray(faces, np.int32)))
    ms.add_mesh(pymeshlab.Mesh(np.asarray(orig_verts, np.float64), np.asarray(orig_faces, np.int32)))
    ms.compute_scalar_by_distance_from_another_mesh_per_vertex(measuremesh=0, refmesh=1, signeddist=False)
    return np.asarray(ms.mesh(0).vertex_scalar_array(), dtype=np.float64)


def diagonal(verts: np.ndarray) -> float:
    """Length of the bounding-box diagonal of verts (V, 3)."""
    return float(np.linalg.norm(np.ptp(verts, axis=0)))
