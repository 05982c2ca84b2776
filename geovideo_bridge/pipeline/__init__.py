"""The whole chain, one module per job: pack (animation -> chart -> geometry images -> coded
track + sideband in one .mkv), rate (the --bpv search), unpack (and back), frames (frame
selection), info (`gvb info`)."""

from __future__ import annotations

from .frames import non_b_frames, parse_frames, select_frames, selected_rate
from .info import bits_per_vertex, file_info, frame_rates
from .pack import PackResult, image_size, make_sideband, one_part, pack, prepare_input, sidecar_path
from .rate import quality_knob, search_rate
from .unpack import (Decoded, DecodedStream, MeshReader, decode_codes, decode_images, iter_unpack, levels_of,
                     mesh_reader, open_packed, read_header, unpack)

__all__ = ["Decoded", "DecodedStream", "MeshReader", "PackResult", "bits_per_vertex", "decode_codes",
           "decode_images", "file_info", "frame_rates", "image_size", "iter_unpack", "levels_of", "make_sideband",
           "mesh_reader", "one_part", "prepare_input",
           "non_b_frames", "open_packed", "pack", "parse_frames", "quality_knob", "read_header", "search_rate",
           "select_frames", "selected_rate", "sidecar_path", "unpack"]
