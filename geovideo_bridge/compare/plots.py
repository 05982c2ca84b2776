"""The report's charts (matplotlib, Agg): rate-distortion, PSNR per frame, coding speed; PNG bytes."""

from __future__ import annotations

import io
import math

import numpy as np

from .claims import curve, families
from .runs import UNCODED, Run

BASELINE_MARKERS = "sv^DPX"
BASELINE_GREYS = ("#4d4d4d", "#7a7a7a", "#a3a3a3", "#2e2e2e")  # the uncoded video is black


def new_figure(width: float, height: float):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=110, layout="constrained")


def png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", facecolor="white")
    return buf.getvalue()


def colours(runs: list[Run]) -> dict[str, tuple]:
    """One colour per family, stable across the charts: distinct hues for the lossy geometry videos,
    another palette for the lossless ones, greys for the baselines (told apart by their markers)."""
    from matplotlib import colormaps
    from matplotlib.colors import to_rgba

    out = {}
    others = [f for f in families(runs, "baseline", "all") if f != UNCODED]
    for names, palette in ((families(runs, "video"), colormaps["tab10"].colors),
                           (families(runs, "video", "lossless"), colormaps["Dark2"].colors),
                           (others, BASELINE_GREYS)):
        out.update({f: to_rgba(palette[k % len(palette)]) for k, f in enumerate(names)})
    out[UNCODED] = to_rgba("black")
    return out


def marker(runs: list[Run], family: str) -> str:
    """"o" for a geometry video, one of BASELINE_MARKERS per baseline."""
    names = families(runs, "baseline", "all")
    return BASELINE_MARKERS[names.index(family) % len(BASELINE_MARKERS)] if family in names else "o"


def style(ax, xlabel: str, ylabel: str, title: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11, loc="left")
    ax.grid(True, which="both", alpha=0.25)
    ax.spines[["top", "right"]].set_visible(False)


def psnr_cap(runs: list[Run]) -> float:
    """Top of the PSNR axes: 8 dB above every run but the float32 copies (whose 300+ dB is rounding noise)."""
    values = [p for r in runs if r.ok and r.family != "raw float32" for p in r.errors["psnr"] if math.isfinite(p)]
    return max(values, default=100.0) + 8


def capped(ax, x, y, cap: float, colour) -> np.ndarray:
    """y with values above cap put on it, each such point labelled with its true value."""
    y = np.asarray(y, dtype=np.float64)
    for xx, yy in zip(x, y):
        if yy > cap:
            ax.annotate(f"{yy:.0f} dB" if math.isfinite(yy) else "exact", (xx, cap), textcoords="offset points",
                        xytext=(0, -12), ha="center", fontsize=7, color=colour)
    return np.minimum(y, cap)


def rd_chart(runs: list[Run]) -> bytes | None:
    """Mean PSNR against bpv (log axis): a line per lossy codec and baseline, a point per lossless run."""
    col = colours(runs)
    cap = psnr_cap(runs)
    fig = new_figure(8.4, 4.8)
    ax = fig.add_subplot()
    lines = [(f, "o-", 1.8, 5, f) for f in families(runs, "video")]
    lines += [(f, marker(runs, f) + "--", 1.2, 6, f) for f in families(runs, "baseline", "all")]
    lines += [(f, "*", 0, 11, f"{f} (lossless)") for f in families(runs, "video", "lossless")]
    drawn = 0
    for f, fmt, lw, ms, label in lines:
        b, p = curve(runs, f)
        ax.plot(b, capped(ax, b, p, cap, col[f]), fmt, color=col[f], label=label, lw=lw, ms=ms)
        drawn += len(b)
    if not drawn:
        return None
    ax.set_xscale("log")
    style(ax, "bits per vertex (all file bytes, log scale)", "mean PSNR (dB)", "Rate-distortion")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    return png(fig)


def nearest(runs: list[Run], family: str, bpv: float) -> Run | None:
    """The family's successful run closest to bpv in log scale."""
    found = [r for r in runs if r.family == family and r.ok and r.bpv]
    return min(found, key=lambda r: abs(math.log(r.bpv / bpv))) if found else None


def at_rate(runs: list[Run], bpv: float) -> list[Run]:
    """One run per codec and baseline (geometry videos first): the one nearest bpv."""
    names = families(runs, "video", "all") + families(runs, "baseline", "all")
    return [r for f in names if (r := nearest(runs, f, bpv)) is not None]


def frames_chart(runs: list[Run], bpv: float) -> bytes | None:
    """PSNR of every evaluated frame for each lossy codec and baseline whose run nearest bpv is within a
    factor 2 of it (the paper's Figures 6 and 7), under the uncoded 16-bit video's (the remeshing
    error, what lossless tracks keep)."""
    from matplotlib.ticker import MaxNLocator

    col = colours(runs)
    chosen = [r for r in at_rate(runs, bpv) if r.family == UNCODED or (not r.lossless and 0.5 <= r.bpv / bpv <= 2)]
    if not chosen:
        return None
    fig = new_figure(8.4, 4.2)
    ax = fig.add_subplot()
    for r in chosen:
        video = r.kind == "video"
        ax.plot(r.frames, r.errors["psnr"], marker(runs, r.family) + ("-" if video else "--"), color=col[r.family],
                ms=4, lw=1.6 if video else 1.0, label=f"{r.family} ({r.bpv:.2f} bpv)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    style(ax, "frame", "PSNR (dB)", f"PSNR per frame near {bpv:g} bpv")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    return png(fig)


def log_axis(ax, low: float, high: float) -> None:
    """A log x axis over at least one whole decade, ticks labelled as plain numbers."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ax.set_xscale("log")
    ax.set_xlim(min(low / 2, 10 ** math.floor(math.log10(low))), high * 4)
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def speed_chart(runs: list[Run], bpv: float) -> bytes | None:
    """Encode and decode frames per second, one bar per codec (its run nearest bpv), log axis."""
    chosen = [r for r in at_rate(runs, bpv) if r.summary()["encode_fps"] and r.summary()["decode_fps"]]
    if not chosen:
        return None
    col = colours(runs)
    fig = new_figure(8.4, 0.9 + 0.32 * len(chosen))
    axes = fig.subplots(1, 2, sharey=True)
    y = np.arange(len(chosen))
    for ax, key, title in zip(axes, ("encode_fps", "decode_fps"), ("Encode", "Decode")):
        values = [r.summary()[key] for r in chosen]
        ax.barh(y, values, color=[col[r.family] for r in chosen], height=0.7)
        for yy, v in zip(y, values):
            ax.text(v, yy, f" {v:.0f}" if v >= 10 else f" {v:.2g}", va="center", fontsize=7)
        log_axis(ax, min(values), max(values))
        style(ax, "frames per second (log scale)", "", f"{title} speed near {bpv:g} bpv")
        ax.grid(True, axis="y", alpha=0)
    axes[0].set_yticks(y, [r.family for r in chosen], fontsize=8)
    axes[0].invert_yaxis()
    return png(fig)


def colour_bar(fig, axes, cmap: str, clim: tuple[float, float], label: str, log: bool = False) -> None:
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import LogNorm, Normalize

    norm = LogNorm(*clim) if log else Normalize(*clim)
    fig.colorbar(ScalarMappable(norm, cmap), ax=axes, label=label, shrink=0.85, extend="both" if log else "max")


def crop_white(images: list[np.ndarray], margin: int = 6) -> list[np.ndarray]:
    """The images (H, W, 3) uint8 cut to the box that holds anything not white in any of them."""
    ink = np.any([np.any(img < 250, axis=2) for img in images], axis=0)
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    if len(rows) == 0:
        return images
    r0, r1 = max(rows[0] - margin, 0), rows[-1] + margin + 1
    c0, c1 = max(cols[0] - margin, 0), cols[-1] + margin + 1
    return [img[r0:r1, c0:c1] for img in images]


def renders_chart(panels: list[list[np.ndarray]], col_titles: list[str], row_titles: list[str], cmap: str,
                  clim: tuple[float, float], label: str) -> bytes:
    """A grid of rendered pictures (H, W, 3) uint8, rows x columns, with one log colour bar for the error."""
    panels = [crop_white(row) for row in panels]
    rows, cols = len(panels), len(panels[0])
    aspect = max(img.shape[1] / img.shape[0] for row in panels for img in row)
    fig = new_figure(min(2.8 * cols * aspect + 1.2, 13), 2.8 * rows + 0.3)
    axes = fig.subplots(rows, cols, squeeze=False)
    for i, row in enumerate(panels):
        for j, img in enumerate(row):
            ax = axes[i, j]
            ax.imshow(img)
            ax.set_axis_off()
            ax.set_title(f"{row_titles[i]}: {col_titles[j]}", fontsize=9)
    colour_bar(fig, axes, cmap, clim, label, log=True)
    return png(fig)


def images_chart(rgb: np.ndarray, maps: list[tuple[str, np.ndarray]], rgb_title: str, cmap: str,
                 clim: tuple[float, float], label: str) -> bytes:
    """A geometry image (N, N, 3) in [0, 1] beside scalar maps (N, N) on one colour scale."""
    fig = new_figure(3.0 * (1 + len(maps)) + 1.0, 3.3)
    axes = fig.subplots(1, 1 + len(maps), squeeze=False)[0]
    for ax, (title, img) in zip(axes, [(rgb_title, rgb), *maps]):
        if img.ndim == 3:
            ax.imshow(img, interpolation="nearest")
        else:
            ax.imshow(img, cmap=cmap, vmin=clim[0], vmax=clim[1], interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()
    colour_bar(fig, axes[1:], cmap, clim, label)
    return png(fig)
