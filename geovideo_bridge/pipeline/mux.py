"""`gvb mux`: a video coded outside gvb, or an image sequence, back into a gvb file.

- A video (any codec and container ffmpeg reads): its first video track is copied as it is (no
  re-encoding) into the file, read on unpack by the "external" codec (coding/external.py) at its
  own depth: 4:4:4 YUV or RGB of 10, 12 or 16 bits.
- A folder or glob of 16-bit PNG or TIFF frames (what `gvb frames` writes): coded into a
  lossless FFV1 track, as `gvb pack` codes its own.

The sideband is sideband.json as `gvb frames` wrote it (frame types, coding order and maps as
well: residual sequences decode by its prediction), validated, and checked against the track:
image side, frame count, pixel format, depth (a residual sequence needs 16 bits: its P/B frames
are residual + 32768; a track of fewer bits carries rescaled 16-bit codes, which only a 16-bit
quantization gives), and the codes of an image sequence's I-frames against the quantization's
range. The attachments the sideband lists are read from the sideband's folder.
"""

from __future__ import annotations

import dataclasses
import glob
import os
from pathlib import Path

from ..atomic import AtomicOutput, refuse_overwrite
from ..coding import CODECS, get_codec
from ..coding.external import source_of
from ..container.blocktrack import MatroskaFile, guard
from ..container.sideband import Codec as CodecPart, Sideband, encode_sideband
from ..container.sideband_json import read_json_file
from ..container.track import BLOCK_CODEC_PREFIX, write_gvb
from ..errors import GvbError
from ..ffmpeg import probe, run_ffmpeg
from ..formats.images import IMAGE_SUFFIXES, read_image
from ..formats.objply import natural_key
from ..gim import original, texture
from .unpack import open_packed

_MIME = {"texture": texture.MIME, "colors": texture.MIME, "connectivity": original.MIME}
# decoders that are lossless whatever their options (informative: the sideband's codec.lossless)
_LOSSLESS = ("ffv1", "ffvhuff", "huffyuv", "png", "utvideo", "magicyuv", "rawvideo", "zlib", "qtrle")


def image_files(source) -> list[Path] | None:
    """The image files of a folder (frame_*.png / .tif / .tiff / .exr) or a glob, in natural
    order; None when ``source`` is neither (a video file)."""
    text = os.fspath(source)
    if os.path.isdir(text):
        files = [p for p in Path(text).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.name.startswith("frame_")]
    elif any(ch in text for ch in "*?["):
        files = [Path(p) for p in glob.glob(text) if Path(p).suffix.lower() in IMAGE_SUFFIXES]
    else:
        return None
    if not files:
        raise GvbError("no frame_*.png, .tif or .exr images", source)
    return sorted(files, key=lambda p: natural_key(p.name))


def _residual(sb: Sideband) -> bool:
    return any(t != "I" for t in sb.frame_types)


def _frames_of_images(files: list[Path], sb: Sideband):
    """uint16 (N, N, 3) samples of each image, checked (16-bit RGB, N x N, I-frame codes in range)."""
    size, top = sb.image.size, (1 << sb.quantization.bits) - 1
    kinds = [sb.frame_types[f] for f in sb.coding.order]
    for path, kind in zip(files, kinds):
        pixels, fmt = read_image(path)
        if fmt != "uint16":
            raise GvbError(f"the image is {fmt}: gvb mux reads 16-bit PNG or TIFF frames of codes "
                           "(EXR frames hold positions; write png16 or tiff16 with gvb frames)", path)
        if pixels.shape != (size, size, 3):
            raise GvbError(f"the image is {pixels.shape[1]}x{pixels.shape[0]} with {pixels.shape[2]} channels, "
                           f"the sideband says {size}x{size} RGB", path)
        if kind == "I" and int(pixels.max()) > top:
            raise GvbError(f"the image holds code {int(pixels.max())}, the sideband's {sb.quantization.bits}-bit "
                           f"quantization tops at {top}", path)
        yield pixels


def _count_frames(video) -> int:
    """Video packets (coded frames) of the first video track, without decoding."""
    import av

    with av.open(os.path.abspath(video), "r") as container:
        stream = container.streams.video[0]
        return sum(1 for packet in container.demux(stream) if packet.size)


def _check_video(video, sb: Sideband) -> dict:
    """The probed track (``probe``'s dict), after the checks against the sideband; GvbError otherwise."""
    info = probe(video)
    size = sb.image.size
    if (info["width"], info["height"]) != (size, size):
        raise GvbError(f"the video is {info['width']}x{info['height']}, the sideband says {size}x{size}", video)
    source = source_of(info["pix_fmt"], video)
    if _residual(sb) and source.depth != 16:
        raise GvbError(f"the video has {source.depth}-bit samples: a residual sequence (P/B frames as "
                       "residual + 32768) needs 16 bits", video)
    if source.depth < 16 and sb.quantization.bits != 16:
        raise GvbError(f"the video has {source.depth}-bit samples, which carry rescaled 16-bit codes; the "
                       f"sideband quantizes to {sb.quantization.bits} bits (code the frames at 16 bits)", video)
    return info


def _copy_track(video, out: AtomicOutput) -> tuple[str, str]:
    """(a video-only Matroska copy of the first video track (no re-encoding), its CodecID)."""
    tmp = out.temp(".video.mkv")
    run_ffmpeg(["-i", os.path.abspath(video), "-map", "0:v:0", "-c", "copy", "-fflags", "+bitexact",
                "-map_metadata", "-1", "-map_chapters", "-1", "-f", "matroska", tmp], path=video)
    with guard(video):
        f = MatroskaFile(tmp)
        f.close()
    if f.codec_id.startswith(BLOCK_CODEC_PREFIX):
        raise GvbError(f"the track is a gvb block track ({f.codec_id}): it is a gvb file already", video)
    return tmp, f.codec_id


def _attachments(sb: Sideband, folder: Path) -> tuple:
    files = []
    for role, name in sb.attachments.items():
        path = folder / name
        if Path(name).name != name or not path.is_file():
            raise GvbError(f"the sideband lists attachment {name!r} ({role}), which is not beside it", path)
        files.append((name, _MIME.get(role, "application/octet-stream"), path.read_bytes()))
    return tuple(files)


def mux(source, sideband_json, out_path, force: bool = False) -> tuple[Path, Sideband]:
    """Write the gvb file ``out_path`` (atomically) of a video or image sequence ``source`` and
    its sideband.json; (the path, the file's checked sideband). The written file opens like any
    packed file (it is checked before it replaces ``out_path``)."""
    out_path = Path(out_path)
    refuse_overwrite(out_path, force)
    if not out_path.parent.is_dir():
        raise GvbError("the output folder does not exist", out_path.parent)
    sb, _ = read_json_file(sideband_json, CODECS)
    attachments = _attachments(sb, Path(sideband_json).parent)
    files = image_files(source)
    out = AtomicOutput(out_path)
    with out:
        if files is not None:
            if len(files) != sb.frames:
                raise GvbError(f"{len(files)} images, the sideband says {sb.frames} frames", source)
            ffv1 = get_codec("ffv1")
            track = out.temp(".video.mkv")
            ffv1.encode(_frames_of_images(files, sb), sb.image.size, sb.fps, track)
            codec_id, part = ffv1.codec_id, CodecPart(name="ffv1", lossless=True, preset="mux")
        else:
            if not os.path.isfile(source):
                raise GvbError("no such file, folder or glob of frames", source)
            info = _check_video(source, sb)
            track, codec_id = _copy_track(source, out)
            count = _count_frames(track)
            if count != sb.frames:
                raise GvbError(f"the video has {count} frames, the sideband says {sb.frames}", source)
            part = CodecPart(name="external", lossless=info["codec"] in _LOSSLESS, preset="external",
                             options={"codec": info["codec"], "codec_id": codec_id, "pix_fmt": info["pix_fmt"]})
        sb = dataclasses.replace(sb, codec=part)
        write_gvb(out.tmp, track, encode_sideband(sb, out_path), attachments, codec_id=codec_id,
                  size=sb.image.size, fps=sb.fps, keyframes=[t == "I" for t in sb.frame_types])
        _, sb = open_packed(out.tmp)
    return out_path, sb

