"""Rate-distortion curves and the paper's claims checked in words (interpolating in log bpv)."""

from __future__ import annotations

import math

import numpy as np

from .baselines import NAIVE_PCA
from .runs import UNCODED, Run

Curve = tuple[np.ndarray, np.ndarray]  # (bpv ascending, mean PSNR dB)


def curve(runs: list[Run], family: str) -> Curve:
    """The family's successful runs with a finite mean PSNR, by bpv (the best PSNR where bpvs tie)."""
    best: dict[float, float] = {}
    for r in runs:
        if r.family == family and r.ok and math.isfinite(p := r.summary()["psnr_mean"]):
            best[r.bpv] = max(p, best.get(r.bpv, -math.inf))
    b = np.array(sorted(best))
    return b, np.array([best[x] for x in b])


def psnr_at(c: Curve, bpv: float, slack: float = 1.05) -> float | None:
    """Mean PSNR at bpv, linear in log bpv; None outside the measured range (widened by slack at both ends)."""
    b, p = c
    if len(b) == 0 or not b[0] / slack <= bpv <= b[-1] * slack:
        return None
    return float(np.interp(np.log(bpv), np.log(b), p))


def bpv_at(c: Curve, psnr: float) -> float | None:
    """The bpv that reaches psnr on the curve's upper envelope (log-bpv interpolation); None if out of range."""
    b, p = c
    if len(b) == 0:
        return None
    env = np.maximum.accumulate(p)
    rising = np.r_[True, np.diff(env) > 0]
    b, env = b[rising], env[rising]
    if not env[0] <= psnr <= env[-1]:
        return None
    return float(np.exp(np.interp(psnr, env, np.log(b))))


def families(runs: list[Run], kind: str, which: str = "lossy") -> list[str]:
    """Family names of successful runs of kind ("video", "baseline"), in first-seen order;
    which: "lossy", "lossless" or "all"."""
    keep = {"lossy": lambda r: not r.lossless, "lossless": lambda r: r.lossless, "all": lambda r: True}[which]
    return list(dict.fromkeys(r.family for r in runs if r.kind == kind and r.ok and keep(r)))


def span(runs: list[Run], family: str) -> str:
    """Where the family was measured, in words: its bpv range, "no successful runs" or "not run"
    (such as the baselines with --no-baselines)."""
    b = curve(runs, family)[0]
    if len(b) == 0:
        return "no successful runs" if any(r.family == family for r in runs) else "not run"
    return f"measured at {b[0]:.2f} bpv" if len(b) == 1 else f"measured {b[0]:.2f}-{b[-1]:.2f} bpv"


def claim(title: str, text: str, holds: bool | None) -> dict:
    return {"title": title, "text": text, "holds": holds}


def p_vs_i(runs: list[Run]) -> dict:
    """The paper's claim: affine P-frames at 4 bpv beat I-frames only at 8 bpv (same codec)."""
    title = "P-frames at 4 bpv vs I-frames only at 8 bpv"
    lossy = families(runs, "video")
    types = {f: "".join(r.frame_types for r in runs if r.family == f and r.ok) for f in lossy}
    codec = {r.family: r.codec for r in runs}
    pairs = [(p, i) for p in lossy if "P" in types[p] for i in lossy
             if codec[i] == codec[p] and set(types[i]) == {"I"}]
    if not pairs:
        return claim(title, "not measured: needs a preset with affine P-frames and one with I-frames only on the "
                            "same codec (such as wavelet and wavelet-i)", None)
    pairs.sort(key=lambda pi: (codec[pi[0]] != "wavelet", "B" in types[pi[0]]))
    p_fam, i_fam = pairs[0]
    a, b = psnr_at(curve(runs, p_fam), 4), psnr_at(curve(runs, i_fam), 8)
    if a is None or b is None:
        return claim(title, f"not measured: {p_fam} ({span(runs, p_fam)}) at 4 bpv and {i_fam} "
                            f"({span(runs, i_fam)}) at 8 bpv are needed", None)
    verdict = (f"the claim holds: P-frames at half the rate are {a - b:.1f} dB better" if a >= b else
               f"the claim does not hold here: P-frames at half the rate are {b - a:.1f} dB worse")
    return claim(title, f"{p_fam} (affine P-frames) at 4 bpv: {a:.1f} dB; {i_fam} (I-frames only) at 8 bpv: "
                        f"{b:.1f} dB; {verdict}.", a >= b)


def best_video_at(runs: list[Run], bpv: float) -> tuple[str, float] | None:
    """(family, PSNR) of the lossy geometry video with the highest interpolated PSNR at bpv."""
    found = [(f, p) for f in families(runs, "video") if (p := psnr_at(curve(runs, f), bpv)) is not None]
    return max(found, key=lambda fp: fp[1]) if found else None


def video_vs_pca_equal_rate(runs: list[Run]) -> dict:
    """Who wins at each rate the careful PCA was measured at: its PSNR (and the share of its rate the
    faces take) against the best geometry video's at the same bpv (interpolated), and the naive
    PCA's there for reference."""
    title = "Best geometry video vs careful PCA at equal rate"
    points = sorted((r.bpv, r.summary()["psnr_mean"], r.params.get("connectivity_bytes", 0) / r.bytes * r.bpv)
                    for r in runs if r.family == "pca" and r.ok)
    naive, words, wins = curve(runs, NAIVE_PCA), [], []
    for bpv, pca, faces in points:
        best = best_video_at(runs, bpv)
        if best is None:
            continue
        fam, video = best
        who = f"PCA wins by {pca - video:.1f} dB" if pca > video else f"{fam} wins by {video - pca:.1f} dB"
        old = psnr_at(naive, bpv)
        words.append(f"at {bpv:.2f} bpv careful PCA {pca:.1f} dB ({faces:.2f} bpv of it the faces), "
                     f"{fam} {video:.1f} dB ({who}"
                     + (f"; the 16-bit PCA without entropy coding {old:.1f} dB)" if old is not None else ")"))
        wins.append(video >= pca)
    if not words:
        return claim(title, "not measured: needs the careful PCA and a lossy geometry video at a common rate "
                            f"(PCA {span(runs, 'pca')})", None)
    summary = ("the geometry video wins at every rate" if all(wins) else
               "the careful PCA wins at every rate" if not any(wins) else
               f"the geometry video wins at {sum(wins)} of {len(wins)} rates")
    return claim(title, "; ".join(words) + f". So {summary}.", all(wins))


def video_vs_pca(runs: list[Run]) -> dict:
    """The paper's claim: the geometry video at 2 bpv beats PCA at 8 bpv, checked against the careful
    PCA. Where PCA was not measured around 8 bpv, its nearest stream bounds it: the smallest one
    (above 8) from below, the largest one (below 8) from above."""
    title = "Best geometry video at 2 bpv vs careful PCA at 8 bpv"
    best, c = best_video_at(runs, 2), curve(runs, "pca")
    pca, where, side = psnr_at(c, 8), "at 8 bpv", 0
    if pca is None and len(c[0]) and c[0][0] > 8:
        pca, where, side = float(c[1][0]), f"with its smallest stream, {c[0][0]:.2f} bpv (at 8 bpv only worse)", 1
    elif pca is None and len(c[0]) and c[0][-1] < 8:
        pca, where, side = float(c[1][-1]), f"at {c[0][-1]:.2f} bpv, its highest rate (at 8 bpv only better)", -1
    if best is None or pca is None:
        return claim(title, "not measured: needs a lossy geometry video at 2 bpv and PCA at 8 bpv "
                            f"(PCA {span(runs, 'pca')})", None)
    fam, a = best
    if a >= pca and side >= 0:
        verdict, holds = f"the claim holds: the geometry video is {a - pca:.1f} dB better with a quarter of the bits", True
    elif a < pca and side <= 0:
        verdict, holds = f"the claim does not hold: careful PCA is {pca - a:.1f} dB better", False
    else:
        verdict, holds = "this says nothing about PCA at 8 bpv", None
    return claim(title, f"{fam} at 2 bpv: {a:.1f} dB; careful PCA {where}: {pca:.1f} dB; {verdict}.", holds)


def video_vs_draco(runs: list[Run], draco: str) -> dict:
    """Bits the best geometry video needs at each PSNR a Draco run reached, as a share of Draco's."""
    title = f"Bits vs {draco} at equal PSNR"
    points = [(r.bpv, r.summary()["psnr_mean"]) for r in runs if r.family == draco and r.ok]
    lossy = families(runs, "video")
    ratios, words = [], []
    for d_bpv, psnr in sorted(points):
        found = [(b, f) for f in lossy if (b := bpv_at(curve(runs, f), psnr)) is not None]
        if found:
            v_bpv, fam = min(found)
            ratios.append(v_bpv / d_bpv)
            who = "Draco wins" if v_bpv > d_bpv else "the geometry video wins"
            words.append(f"at {psnr:.1f} dB {draco} takes {d_bpv:.2f} bpv, {fam} {v_bpv:.2f} bpv "
                         f"({100 * v_bpv / d_bpv:.0f}%: {who})")
    if not ratios:
        return claim(title, f"not measured: no {draco} run reaches a PSNR inside a geometry video's measured range",
                     None)
    mean = float(np.exp(np.mean(np.log(ratios))))
    return claim(title, "; ".join(words) + f". On average the geometry video needs {100 * mean:.0f}% of "
                                          f"{draco}'s bits for the same PSNR.", mean < 1)


def lossless_floor(runs: list[Run]) -> dict | None:
    """What the lossless tracks cost against the uncoded 16-bit video, and the remeshing error they keep."""
    ref = next((r for r in runs if r.family == UNCODED and r.ok), None)
    exact = [r for r in runs if r.kind == "video" and r.lossless and r.ok]
    if ref is None or not exact:
        return None
    best = min(exact, key=lambda r: r.bpv)
    return claim("Lossless tracks and the remeshing floor",
                 f"the uncoded 16-bit geometry video takes {ref.bpv:.1f} bpv; {best.name}, the smallest lossless "
                 f"track, {best.bpv:.1f} bpv ({100 * best.bpv / ref.bpv:.0f}%). Its mean PSNR of "
                 f"{best.summary()['psnr_mean']:.1f} dB is the remeshing error of this image size, the ceiling the "
                 "lossy geometry videos approach.", None)


def all_claims(runs: list[Run]) -> list[dict]:
    """Every claim the runs allow a statement about, missing data said in words."""
    out = [p_vs_i(runs), video_vs_pca(runs), video_vs_pca_equal_rate(runs)]
    out += [video_vs_draco(runs, d) for d in families(runs, "baseline", "all") if d.startswith("draco")]
    floor = lossless_floor(runs)
    return out + ([floor] if floor else [])
