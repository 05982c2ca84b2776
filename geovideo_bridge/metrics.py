"""Surface distance between an original and a reconstructed mesh (pymeshlab's Hausdorff filter)."""

from __future__ import annotations

import numpy as np


def one_sided_rms(src_verts: np.ndarray, src_faces: np.ndarray, dst_verts: np.ndarray, dst_faces: np.ndarray,
                  samples: int) -> tuple[float, float]:
    """(RMS, max) distance from points sampled on the source surface to the target surface."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(src_verts, np.float64), np.asarray(src_faces, np.int32)))
    ms.add_mesh(pymeshlab.Mesh(np.asarray(dst_verts, np.float64), np.asarray(dst_faces, np.int32)))
    r = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, sampleface=True,
                                  samplenum=samples)
    return float(r["RMS"]), float(r["max"])


def surface_distance(orig_verts: np.ndarray, orig_faces: np.ndarray, rec_verts: np.ndarray, rec_faces: np.ndarray,
                     samples: int | None = None) -> dict:
    """Symmetric surface distance of one frame, relative to the original's bounding-box diagonal.

    Inputs: (V, 3) / (F, 3) original, (M, 3) / (G, 3) reconstruction.
    Returns rms and hausdorff in model units, rms_rel and hausdorff_rel (fractions of the diagonal)
    and psnr = 20 log10(diagonal / rms) in dB. The RMS is the larger of the two one-sided RMS
    distances (as in the paper and Khodakovsky et al.).
    """
    n = samples or max(20000, 2 * (len(orig_faces) + len(rec_faces)))
    ab = one_sided_rms(orig_verts, orig_faces, rec_verts, rec_faces, n)
    ba = one_sided_rms(rec_verts, rec_faces, orig_verts, orig_faces, n)
    diag = float(np.linalg.norm(np.ptp(orig_verts[np.unique(orig_faces)], axis=0)))
    rms, hd = max(ab[0], ba[0]), max(ab[1], ba[1])
    return {"rms": rms, "hausdorff": hd, "rms_rel": rms / diag, "hausdorff_rel": hd / diag,
            "psnr": float(20 * np.log10(diag / rms)) if rms > 0 else float("inf"), "diagonal": diag}


def kg_error(original: np.ndarray, decoded: np.ndarray) -> float:
    """Karni & Gotsman's animation error in percent, on the original connectivity.

    Inputs: (T, V, 3) original and decoded positions, vertex for vertex.
    Returns 100 * ||A - A'||_F / ||A - E(A)||_F, where E(A) puts each frame's centroid at
    every vertex of that frame.
    """
    a, b = np.asarray(original, np.float64), np.asarray(decoded, np.float64)
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"kg_error needs two (T, V, 3) arrays of one shape, not {a.shape} and {b.shape}")
    spread = np.linalg.norm(a - a.mean(axis=1, keepdims=True))
    if spread == 0:
        raise ValueError("kg_error is undefined when every frame collapses to its centroid")
    return float(100 * np.linalg.norm(a - b) / spread)
