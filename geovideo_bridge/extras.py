"""The optional extras (what a command needs beyond the core install) and the versions of what makes
the bytes (`gvb info --versions`, the compare report)."""

from __future__ import annotations

import importlib.util
import subprocess

from .errors import GvbError

EXTRAS = {"compare": ("matplotlib", "pyvista", "DracoPy", "pymeshlab"), "usd": ("pxr",),
          "batch": ("dask", "distributed")}
# the packages whose versions decide a file's bytes: numpy, the two ffmpeg builds, the entropy and image coders
PACKAGES = ("geovideo-bridge", "numpy", "imageio-ffmpeg", "av", "constriction", "OpenEXR", "opencv-python-headless")


def _importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # blocked, or in sys.modules as None
        return False


def require(extra: str, what: str, path: object | None = None) -> None:
    """Raise GvbError "<what> needs the <extra> extra: pip install ..." unless every module of
    EXTRAS[extra] can be imported. `what` names the command or the kind of file."""
    if not all(_importable(m) for m in EXTRAS[extra]):
        raise GvbError(f'{what} needs the {extra} extra: pip install "geovideo-bridge[{extra}]"', path)


def ffmpeg_version() -> str:
    """The first line of `ffmpeg -version` of the ffmpeg gvb runs (imageio-ffmpeg's, or $GVB_FFMPEG)."""
    from .ffmpeg import ffmpeg_exe

    exe = ffmpeg_exe()
    try:
        out = subprocess.run([exe, "-version"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as err:
        raise GvbError(f"cannot run ffmpeg -version ({err})", exe) from None
    return out.splitlines()[0] if out else "unknown"


def libav_versions() -> str:
    """The libav* libraries PyAV is built on: 'libavutil 60.26.103, libavcodec ...'."""
    import av

    return ", ".join(f"{name} {'.'.join(map(str, v))}" for name, v in av.library_versions.items())


def versions(packages: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """Python, each installed package's version (None where missing), ffmpeg's version line and
    PyAV's libav* versions."""
    import platform
    from importlib import metadata  # 40 ms of imports (email, zipfile...) that the other commands do not need

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    out["ffmpeg"] = ffmpeg_version()
    out["av libraries"] = libav_versions()
    return out
