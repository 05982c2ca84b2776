"""Several charts for one part (chart/split.py, gim/partsplit.py): regions, linked seams, the
measured decision, watertight decoding at every level, and the sideband's chart_parts."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from geovideo_bridge.chart.boundary import Segment, allocate_lengths
from geovideo_bridge.chart.split import split_regions
from geovideo_bridge.chart.topology import check_chartable, face_components
from geovideo_bridge.container.track import open_gvb
from geovideo_bridge.errors import GvbError
from geovideo_bridge.gim import atlas as at
from geovideo_bridge.gim.gridmesh import chart_labels
from geovideo_bridge.pipeline import pack, unpack
from geovideo_bridge.repair import prepare
from geovideo_bridge.samples import bending_torus

SIZE = 129


def ring():
    """A thin bending ring (genus 1, 1152 vertices): one square stretches it 2.4 times."""
    return bending_torus(frames=4, major=96, minor=12, thickness=0.12)


@pytest.fixture(scope="module")
def split_atlas():
    prep = prepare(ring())
    return prep, at.build_atlas(prep.anim, prep.parts.labels, SIZE)


def test_regions_are_clean_connected_pieces():
    anim = ring()
    labels = split_regions(anim.faces, anim.positions, 6)
    assert labels.max() + 1 == 6
    for r in range(6):
        faces = anim.faces[labels == r]
        check_chartable(faces, anim.n_vertices, "region")  # manifold, one piece, orientable
        assert face_components(faces)[0] == 1


def test_fixed_segments_keep_their_length():
    segs = [Segment(0, 1, np.arange(2), np.array([0.0, 1.0]), "border", length3d=x) for x in (1.0, 5.0, 1.0)]
    segs[1].fixed = 4
    units = allocate_lengths(segs, 16)
    assert units[1] == 4 and sum(units) == 16
    segs[0].fixed = segs[2].fixed = 6
    with pytest.raises(ValueError):
        allocate_lengths(segs, 18)  # nothing free is left to fill the perimeter


def test_a_stretched_part_is_split_and_measures_better(split_atlas):
    prep, atlas = split_atlas
    assert len(atlas.charts) > 2 and {c.part for c in atlas.charts} == {0} and atlas.links
    single = at.build_atlas(prep.anim, prep.parts.labels, SIZE, split=False)
    assert len(single.charts) == 1
    frames = np.arange(prep.anim.n_frames)
    assert at.vertex_error(atlas, prep.anim, frames) < 0.95 * at.vertex_error(single, prep.anim, frames)
    covered = np.concatenate([c.faces for c in atlas.charts])
    assert np.array_equal(np.sort(covered), np.arange(prep.anim.n_faces))  # every face in exactly one chart


def test_linked_pixels_read_identical_samples(split_atlas):
    prep, atlas = split_atlas
    s = at.atlas_sampling_matrix(atlas, prep.anim.n_vertices)
    image = s @ prep.anim.positions[1]
    labels = chart_labels(SIZE, atlas.rects).ravel()
    across = [g for g in at.atlas_seam_groups(atlas) if len(set(labels[g])) > 1]
    assert across
    for g in across:
        assert (image[g] == image[g[0]]).all()


@pytest.mark.parametrize("preset", ["ffv1-lossless", "x265-crf"])
def test_split_part_decodes_watertight_at_every_level(tmp_path, split_atlas, preset):
    prep, atlas = split_atlas
    out = tmp_path / "ring.mkv"
    result = pack(prep.anim, out, preset=preset, size=SIZE, chart=atlas)  # lossless: pack checks the decode
    assert result.sideband.chart_parts == (0,) * len(atlas.charts)
    for level in range(atlas.levels + 1):
        decoded = unpack(out, level=level)
        for positions in decoded.positions:
            mesh = trimesh.Trimesh(positions, decoded.faces, process=False)
            assert mesh.is_watertight and mesh.euler_number == 0  # one closed genus-1 surface


def test_chart_parts_only_for_split_parts(tmp_path):
    anim = bending_torus(frames=2, major=24, minor=8)  # small: one chart
    out = tmp_path / "torus.mkv"
    result = pack(anim, out, size=65)
    assert result.sideband.chart_parts == ()
    header = json.loads(open_gvb(out).attachments["gvb-sideband.json"])
    assert "chart_parts" not in header


def test_seam_groups_across_parts_are_refused(split_atlas):
    import dataclasses

    from geovideo_bridge.coding import CODECS
    from geovideo_bridge.container.sideband import check

    prep, atlas = split_atlas
    result_sideband = pack_sideband(prep, atlas)
    check(result_sideband, "ring.mkv", CODECS)
    other = dataclasses.replace(result_sideband, chart_parts=tuple(range(len(atlas.charts))))
    with pytest.raises(GvbError, match="seam group"):
        check(other, "ring.mkv", CODECS)


def pack_sideband(prep, atlas):
    """The sideband pack writes for the prepared ring on atlas (before coding)."""
    from geovideo_bridge.coding import get_codec
    from geovideo_bridge.gim.quantize import sequence_bbox
    from geovideo_bridge.pipeline.pack import make_sideband
    from geovideo_bridge.presets import load_preset

    settings = load_preset("ffv1-lossless")
    lo, hi = sequence_bbox(prep.anim.positions)
    return make_sideband(prep, atlas, settings, get_codec(settings["codec"]), lo, hi, 16)
