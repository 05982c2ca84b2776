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
