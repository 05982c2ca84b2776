"""Code a sequence of geometry images with any codec, with or without affine prediction.

Two kinds of codecs (coding/codec.py):
- stream codecs (ffv1, x265, av1): ffmpeg codes the whole sequence into a video track;
- frame codecs (wavelet, j2k, exr): one self-contained block per frame, in a block track.
This module is the one place that tells them apart.

Affine I/P/B prediction needs the decoder's reconstruction of every reference while encoding
(closed loop): frame codecs give it frame by frame, a lossless stream codec gives it exactly.
Lossy stream codecs use their own inter prediction instead. All images are in code units
(quantized coordinates, 0..2^bits-1) as float64.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Collection, Iterable, Iterator, Sequence

import numpy as np

from ..errors import GvbError
from ..forked import AHEAD_SLOTS, Pool, can_fork, fork_ahead, fork_map, thread_map
from .codec import RESIDUAL_OFFSET, Codec, FrameCodec
from .predict import FrameSpec, Regions, chart_regions, choose_maps, gop_structure, predict

if TYPE_CHECKING:  # imported where used: a file without a temporal transform needs neither (5 ms)
    from . import mixed, temporal


@dataclass(frozen=True)
class Plan:
    """How to code: frame structure, affine map precision and kind ("frame": one map per frame,
    "chart": one per chart of the atlas), codec options (quality included), or a temporal
    transform instead of the frame structure (coding/temporal.py)."""

    gop: int = 1
    bframes: int = 0
    affine_bits: int = 11
    affine: str = "frame"
    lossless: bool = False
    options: dict = field(default_factory=dict)
    temporal: temporal.TemporalPlan | None = None
    mix: mixed.MixPlan | None = None  # with temporal: each segment the transform or I/P/B frames (coding/mixed.py)


@dataclass
class Coded:
    """The result of encode_sequence: frames in coding order, the quantized affine maps of each
    predicted frame (12 per reference, or 12 per reference and chart) and the coded track: one
    block per frame (a frame codec) or a video-only Matroska file (a stream codec), whose
    residual frames carry RESIDUAL_OFFSET. transform: what a temporal transform coded (segments,
    components; None for the frame structure)."""

    specs: list[FrameSpec]
    maps: dict[int, list[int]]
    track: list[bytes] | Path
    transform: temporal.TemporalCoded | None = None
    runs: dict[int, list] = field(default_factory=dict)  # frame codecs: GOP start -> its (spec, maps, block)

    @property
    def keyframes(self) -> list[bool]:
        """Per stored frame, in coding order: an I-frame (which the track indexes), or with a
        temporal transform the first frame of a segment."""
        if self.transform is not None:
            return self.transform.keys
        return [s.kind == "I" for s in self.specs]


def predicts(codec: Codec, plan: Plan) -> bool:
    """Affine prediction is possible with frame codecs and with lossless 16-bit stream codecs (whose
    decoder returns the residuals exactly)."""
    return plan.gop > 1 and (isinstance(codec, FrameCodec) or (plan.lossless and codec.depth >= 16))


def structure(n_frames: int, codec: Codec, plan: Plan) -> list[FrameSpec]:
    if predicts(codec, plan):
        return gop_structure(n_frames, plan.gop, plan.bframes)
    return [FrameSpec(t, "I") for t in range(n_frames)]


STREAM_SEGMENT = 16   # frames of one sampled segment of a stream codec's sequence
SAMPLE_SHARE = 8      # a rate sample holds about 1 / SAMPLE_SHARE of the frames, at least 2 runs


def rate_sample(n_frames: int, codec: Codec, plan: Plan) -> list[int] | None:
    """Display indices of a sample for a rate estimate: whole runs that code the same alone as in
    the whole sequence, spread evenly over it, about 1 / SAMPLE_SHARE of the frames and at least
    two runs; None when that would be half the sequence or more.

    A run is a closed GOP of a predicting frame codec (its P and B frames included, all of gop
    frames: concatenated, such runs get the same frame structure, hence the same blocks), one frame
    of an I-frame-only frame codec, and a segment of STREAM_SEGMENT consecutive frames for a
    stream codec (which predicts with its own GOPs; a segment's first frame becomes an I-frame).
    """
    if plan.temporal is not None:
        return None  # a temporal transform's bases come from the whole segment: no sample codes alone
    length = (plan.gop if predicts(codec, plan) else 1) if isinstance(codec, FrameCodec) else STREAM_SEGMENT
    runs = n_frames // length
    count = max(2, -(-n_frames // (SAMPLE_SHARE * length)))
    if 2 * count * length > n_frames or count > runs:
        return None
    picks = [int((i + 0.5) * runs / count) for i in range(count)]
    return [r * length + t for r in picks for t in range(length)]


def proxy_scales(codec: Codec) -> bool:
    """Whether the share of a sequence's bytes that a rate sample holds can be measured on a
    smaller proxy of the sequence: yes for frame codecs (a sampled run codes alone as in the whole
    sequence, at any image size); no for stream codecs, where a sample's segments start with
    I-frames whose weight changes with the image size (on x265 the proxy was 5-8 % off)."""
    return isinstance(codec, FrameCodec)


def last_uses(order: list[tuple[int, tuple | list]]) -> dict[int, int]:
    """Frame index -> the last position in the coding order of a frame that references it."""
    last: dict[int, int] = {}
    for k, (_, refs) in enumerate(order):
        for r in refs:
            last[r] = k
    return last


def keep_references(recon: dict, index: int, rec: np.ndarray, last_use: dict[int, int], k: int) -> None:
    """After coding position k: keep rec if a later frame references it; forget references no one needs."""
    if last_use.get(index, -1) > k:
        recon[index] = rec
    for old in [i for i in recon if last_use.get(i, -1) <= k]:
        del recon[old]


def encode_sequence(codes_of: Callable[[int], np.ndarray], n_frames: int, size: int, fps: float,
                    codec: Codec, plan: Plan, track_path: Path | None = None,
                    progress: Callable[[int, int], None] | None = None,
                    recon_out: dict[int, np.ndarray] | None = None, regions: Regions | None = None,
                    frames: Collection[int] | None = None, reuse: dict[int, list] | None = None,
                    pool: Pool | None = None) -> Coded:
    """Code frames codes_of(t) (N, N, 3), t = 0..T-1, in the order of the frame structure.

    Stream codecs write their track to track_path. Frame codecs code closed GOPs (each depends on
    nothing before it) on this process and a forked child (forked.fork_map; on two threads where
    it cannot fork, or with recon_out); progress then moves a GOP at a time. Returns the coding
    order (a P/B frame whose 16-bit residual would overflow is coded as an I-frame), the quantized
    maps, and the blocks.
    recon_out, if given, receives the encoder's reconstruction of every frame (what the decoder
    must reproduce bit for bit). codes_of must be safe to call from two threads. regions: the
    charts whose own maps predict them, needed (and used) when plan.affine is "chart".

    frames (a rate sample, rate_sample): code only the GOPs (stream codecs: the frames) that start
    at these frames, the rest as if absent (a stream codec codes them as one stream). reuse: GOP
    start -> that GOP as coded by an earlier call with the same plan (Coded.runs), taken as it is
    (frame codecs: a GOP codes the same alone); ignored with recon_out. A temporal transform codes
    the whole sequence (frames and reuse do not apply: rate_sample gives none for it). pool: a
    forked.Pool that codes a frame codec's GOPs (with codes_of, the codec, plan and regions pickled
    to its child: codes_of a picklable callable over arrays the pool knows) instead of a child
    forked for this call.
    """
    if plan.temporal is not None:
        from . import mixed, temporal
    if plan.temporal is not None and plan.mix is not None:
        frames_plan = replace(plan, temporal=None, mix=None)
        coded = mixed.encode(codes_of, n_frames, size, codec, plan.options, plan.temporal, plan.mix,
                             lambda local, n, recon: encode_sequence(local, n, size, fps, codec, frames_plan,
                                                                     recon_out=recon, regions=regions),
                             plan.lossless, progress, recon_out)
        return Coded(specs=coded.specs, maps=coded.maps, track=coded.blocks, transform=coded)
    if plan.temporal is not None:
        coded = temporal.encode(codes_of, n_frames, size, codec, plan.options, plan.temporal, plan.lossless,
                                progress, recon_out)
        return Coded(specs=[FrameSpec(t, "I") for t in range(n_frames)], maps={}, track=coded.blocks,
                     transform=coded)
    regions = used_regions(plan, regions)
    reuse = reuse if recon_out is None else None
    runs = coded_runs_of(n_frames, codec, plan, frames)
    specs = [spec for run in runs for spec in run]
    n_frames = len(specs)
    blocks = isinstance(codec, FrameCodec)
    done = [0]

    def tick() -> None:
        done[0] += 1
        progress(done[0], n_frames)

    results: list = []
    if blocks:
        reuse = reuse or {}
        outs = [list(reuse.get(run[0].index, [])) for run in runs]
        todo = [k for k, out in enumerate(outs) if not out]
        before = sum(map(len, outs))
        per_run = (n_frames - before) / max(len(todo), 1)

        context = (codes_of, codec, plan, regions)
        coded_run = lambda k: _coded_run(context, runs[k], recon_out)  # noqa: E731

        def gops_done(count: int) -> None:
            if progress:
                progress(before + round(count * per_run), n_frames)

        # closed GOPs on this process and a forked child (forked.py: the pool's, or one forked now; on threads
        # where it cannot fork, and when recon_out, which the child could not fill, is asked for)
        if recon_out is not None:
            mapped = thread_map(coded_run, todo, gops_done)
        elif pool is not None:
            mapped = pool.map(_coded_run, context, [runs[k] for k in todo], gops_done)
        else:
            mapped = fork_map(coded_run, todo, gops_done)
        for k, out in zip(todo, mapped):
            outs[k] = out
        return _gathered(runs, outs)
    codec.encode(_code_frames(codes_of, codec, plan, regions, specs, results, recon_out,
                              tick if progress else None), size, fps, track_path, plan.options)
    return Coded(specs=[spec for spec, _, _ in results], maps={spec.index: maps for spec, maps, _ in results},
                 track=track_path)


def used_regions(plan: Plan, regions: Regions | None) -> Regions | None:
    """The charts' regions a plan codes with: regions for one affine map per chart (ValueError
    without them), None for one map per frame."""
    if plan.affine != "chart":
        return None
    if regions is None:
        raise ValueError("one affine map per chart needs the charts (regions)")
    return regions


def coded_runs_of(n_frames: int, codec: Codec, plan: Plan, frames: Collection[int] | None = None
                  ) -> list[list[FrameSpec]]:
    """The frame structure's runs that code alone (each from an I-frame to the next), in order;
    with frames, only those that start at one of them."""
    runs: list[list[FrameSpec]] = [[]]
    for spec in structure(n_frames, codec, plan):
        if spec.kind == "I" and runs[-1]:
            runs.append([])
        runs[-1].append(spec)
    if frames is not None:
        starts = set(frames)
        runs = [run for run in runs if run[0].index in starts]
    return runs


def _gathered(runs: list[list[FrameSpec]], outs: list[list]) -> Coded:
    """A frame codec's Coded from its runs and what each coded ((spec, maps, block)s)."""
    results = [r for out in outs for r in out]
    return Coded(specs=[spec for spec, _, _ in results], maps={spec.index: maps for spec, maps, _ in results},
                 track=[block for _, _, block in results], runs={run[0].index: out for run, out in zip(runs, outs)})


def encode_sequences(jobs: list[tuple[Callable[[int], np.ndarray], int, int, Collection[int] | None, Regions | None]],
                     codec: FrameCodec, plan: Plan, pool: Pool | None = None) -> list[Coded]:
    """Several sequences of a frame codec coded at once (the rate sample and its proxy): what
    encode_sequence(codes_of, n_frames, size, ..., regions=regions, frames=frames, pool=pool) gives
    for each job (codes_of, n_frames, size, frames, regions), without a temporal transform. Their
    GOPs go into one map (on the pool, or on a child forked now), the longest first (frames times
    pixels), so that neither process waits for the other at the end of one sequence or of all."""
    if plan.temporal is not None:
        raise ValueError("encode_sequences codes closed GOPs, not a temporal transform")
    runs = [coded_runs_of(n, codec, plan, frames) for _, n, _, frames, _ in jobs]
    items = sorted(((j, run) for j, job_runs in enumerate(runs) for run in job_runs),
                   key=lambda item: -len(item[1]) * jobs[item[0]][2] ** 2)
    context = ([(codes_of, used_regions(plan, regions)) for codes_of, _, _, _, regions in jobs], codec, plan)
    mapped = pool.map(_coded_job_run, context, items) if pool is not None else \
        fork_map(lambda item: _coded_job_run(context, item), items)
    done = {(j, run[0].index): out for (j, run), out in zip(items, mapped)}
    return [_gathered(job_runs, [done[j, run[0].index] for run in job_runs]) for j, job_runs in enumerate(runs)]


def _code_frames(codes_of: Callable[[int], np.ndarray], codec: Codec, plan: Plan, regions: Regions | None,
                 run: list[FrameSpec], out: list, recon_out: dict | None = None,
                 tick: Callable[[], None] | None = None) -> Iterator[np.ndarray]:
    """Code one run of frames that refers only to itself (encode_sequence); out collects (spec,
    maps, block). A stream codec's frames are yielded (its payload with RESIDUAL_OFFSET), with
    tick() after each."""
    blocks = isinstance(codec, FrameCodec)
    last_use = last_uses([(s.index, s.refs) for s in run])
    recon: dict[int, np.ndarray] = {}
    for k, spec in enumerate(run):
        current = codes_of(spec.index)
        pred, maps = None, []
        if spec.kind != "I":
            maps = choose_maps(spec, recon, current, plan.affine_bits, regions)
            pred = predict(spec, recon, maps, plan.affine_bits, regions)  # a new array: rounded in place
            np.rint(pred, out=pred)
        payload = current if pred is None else current - pred
        if not blocks and pred is not None and np.abs(payload).max() >= RESIDUAL_OFFSET:
            spec, pred, maps, payload = replace(spec, kind="I", refs=()), None, [], current
        block = None
        if blocks:  # a reconstruction only for frames that others refer to (or recon_out)
            needed = recon_out is not None or last_use.get(spec.index, -1) > k
            block, decoded = codec.encode(payload, pred is not None, plan.options, reconstruct=needed)
        else:
            decoded = payload  # lossless stream: the decoder gets exactly this back
            yield (payload + (0 if pred is None else RESIDUAL_OFFSET)).astype(np.uint16)
        out.append((spec, [q for m in maps for q in m], block))
        # (pred serves as the reconstruction's array: payload no longer needs it)
        rec = None if decoded is None else decoded if pred is None else np.add(pred, decoded, out=pred)
        keep_references(recon, spec.index, rec, last_use, k)
        if recon_out is not None:
            recon_out[spec.index] = rec
        if tick is not None and not blocks:
            tick()


def _coded_run(context: tuple, run: list[FrameSpec], recon_out: dict | None = None) -> list:
    """A frame codec's closed GOP coded (also a Pool's map: context (codes_of, codec, plan, regions));
    its (spec, maps, block)s; recon_out as encode_sequence's."""
    out: list = []
    list(_code_frames(*context, run, out, recon_out))
    return out


def _coded_job_run(context: tuple, item: tuple[int, list[FrameSpec]]) -> list:
    """encode_sequences' item (job, run) coded (context: each job's (codes_of, regions), the codec, the plan)."""
    sources, codec, plan = context
    j, run = item
    codes_of, regions = sources[j]
    return _coded_run((codes_of, codec, plan, regions), run)


def frames_needed(sideband, wanted: Iterable[int]) -> set[int]:
    """Display indices that must be decoded to reconstruct `wanted`: those frames and, transitively,
    their references (a GOP's I-frame, the anchors of a B-frame). sideband: a checked sideband
    (container/sideband.py ``Sideband``, read by attribute here and below)."""
    refs = sideband.coding.references
    needed: set[int] = set()
    todo = list(wanted)
    while todo:
        f = todo.pop()
        if f not in needed:
            needed.add(f)
            todo.extend(refs[f])
    return needed


def stored_span(sideband, needed: set[int]) -> tuple[int, int]:
    """(first, stop): the positions in coding order (= track order) that cover `needed`."""
    at = [k for k, f in enumerate(sideband.coding.order) if f in needed]
    return (at[0], at[-1] + 1) if at else (0, 0)


def decode_track(codec: Codec, track, sideband, path, wanted: Iterable[int] | None = None,
                 level: int = 0) -> Iterator[tuple[int, np.ndarray]]:
    """(display index, reconstructed codes (N, N, 3) float64) of the wanted frames (default all),
    in display order, reading only the stored frames they need (from the I-frame of their GOP).
    level: a level of detail L, every frame (n, n, 3), n = (N - 1) / 2^L + 1, decoded and
    predicted at that size (FrameCodec.decode_level: the wavelet coder leaves out its L finest
    levels of bands; every other codec gives every 2^L-th row and column of its frames, exactly,
    as the prediction is pixel by pixel).

    track: the file's track; a frame codec's has ``blocks(first, stop)`` (bytes), a stream codec's
    ``samples(first, stop, pix_fmt, width, height)`` (uint16 at the codec's depth, of its
    ``picture(size)``); stop None: to the end. A temporal transform's segments: coding/temporal.py.

    A frame codec's blocks are read now and, where this process can fork (forked.fork_ahead),
    decoded by a child forked now, ahead of this process, which predicts (decode_forked);
    else on threads as they are needed (decode_sequence).
    """
    if sideband.temporal is not None:
        from . import temporal

        return (temporal.decode if not sideband.temporal.modes else decode_mixed)(
            codec, track, sideband, path, wanted, level)
    size, step = sideband.image.size, 1 << level
    order, types = sideband.coding.order, sideband.frame_types
    needed = frames_needed(sideband, range(sideband.frames) if wanted is None else wanted)
    first, stop = stored_span(sideband, needed)
    end = None if stop == len(order) else stop
    if isinstance(codec, FrameCodec):
        decode = codec.decode if level == 0 else \
            (lambda b, n, residual, path: codec.decode_level(b, n, residual, level, path))
        head, rest = read_ahead(track.blocks(first, end), stop - first)
        if len(head) == stop - first:
            forked = decode_forked(codec, head, order[first:stop], needed, sideband, path, wanted, level)
            if forked is not None:
                return forked
        stored = ((lambda b=block, f=f: decode(b, size, types[f] != "I", path))
                  for f, block in zip(order[first:stop], itertools.chain(head, rest)))
    else:
        samples = track.samples(first, end, codec.pix_fmt, *codec.picture(size))
        stored = ((lambda x=x, f=f: codec.from_samples(x, size)[::step, ::step].astype(np.float64, order="K")
                   - (0 if types[f] == "I" else RESIDUAL_OFFSET))
                  for f, x in zip(order[first:stop], samples))
    return decode_sequence(stored, sideband, path, wanted, level)


READ_AHEAD_BYTES = 256 << 20  # a frame codec's blocks read before decoding, at most (then one by one)


def read_ahead(blocks: Iterator[bytes], count: int) -> tuple[list[bytes], Iterator[bytes]]:
    """(the first ``count`` blocks of an iterator, read now, fewer past READ_AHEAD_BYTES or where
    it ends or fails; the rest of them, read as they are iterated, where a read error is raised
    again: at its frame, as when reading them one by one)."""
    head: list[bytes] = []
    total = 0
    try:
        while len(head) < count and total <= READ_AHEAD_BYTES:
            block = next(blocks, None)
            if block is None:
                break
            head.append(block)
            total += len(block)
    except GvbError as err:
        return head, _raising(err)
    return head, blocks


def _raising(err: BaseException) -> Iterator:
    raise err
    yield  # a generator


def decode_mixed(codec: Codec, track, sideband, path, wanted: Iterable[int] | None = None,
                 level: int = 0) -> Iterator[tuple[int, np.ndarray]]:
    """decode_track for a mixed file (sideband temporal.modes): segment by segment, the wanted
    frames of a transform segment by temporal.decode, of a segment of I/P/B frames by the frame
    path (its frames refer only to its own, stored as one run); only the segments holding wanted
    frames are read."""
    from . import temporal

    wanted = sorted(set(range(sideband.frames) if wanted is None else wanted))
    frames_only = replace(sideband, temporal=None)
    for a, b, mode in sideband.temporal.spans(sideband.frames):
        mine = [t for t in wanted if a <= t < b]
        if mine:
            yield from (temporal.decode(codec, track, sideband, path, mine, level) if mode == "transform"
                        else decode_track(codec, track, frames_only, path, mine, level))


def affine_regions(sideband, level: int = 0) -> Regions | None:
    """The charts of a file coded with one affine map per chart (sideband coding.affine "chart"),
    in its images at a level of detail; None for one map per frame."""
    if sideband.coding.affine != "chart":
        return None
    from ..gim.gridmesh import level_rects
    from ..gim.levels import level_size

    size = sideband.image.size
    rects = [[0, 0, size]] if sideband.atlas is None else sideband.atlas.rects
    return chart_regions(level_size(size, level), level_rects(rects, level))


def reference_maps(sideband, index: int) -> list[list[int]]:
    """The quantized maps of display frame `index`, one list per reference: 12 coefficients, or 12
    per chart with one map per chart (chart by chart)."""
    transforms, refs = sideband.coding.transforms[index], sideband.coding.references[index]
    step = len(transforms) // max(len(refs), 1)
    return [list(transforms[step * k:step * (k + 1)]) for k in range(len(refs))]


DECODE_THREADS = 2  # frames decode and are predicted on two threads (numpy releases the GIL) while the caller outputs


def decoded_ahead(stored: Iterable[tuple[int, Callable[[], np.ndarray]]], needed: set[int],
                  threads: int = DECODE_THREADS, jobs: dict | None = None) -> Iterator[tuple[int, np.ndarray | None]]:
    """(display index, its decoded payload, or None if not needed) for each (index, decode) of
    ``stored``, in order. The decodes run on ``threads`` worker threads, in order, up to twice as
    many frames ahead of the caller (which outputs the earlier ones meanwhile); an error comes out
    at its frame, as it would decoding one frame after the other. jobs, if given, receives each
    submitted frame's Future (index -> Future) before any later frame is submitted: a decode may
    wait for an earlier frame's result (they start in order, so it is running or done)."""
    from concurrent.futures import ThreadPoolExecutor  # (4 ms: not for a forked decode)

    pending: deque = deque()
    with ThreadPoolExecutor(threads) as pool:
        try:
            for index, load in stored:
                job = pool.submit(load) if index in needed else None
                if jobs is not None and job is not None:
                    jobs[index] = job
                pending.append((index, job))
                if len(pending) > 2 * threads:
                    index, job = pending.popleft()
                    yield index, None if job is None else job.result()
            while pending:
                index, job = pending.popleft()
                yield index, None if job is None else job.result()
        finally:  # the caller stopped early, or a decode failed: drop what has not started
            for _, job in pending:
                if job is not None:
                    job.cancel()


AHEAD_BYTES = 64 << 20  # shared memory for the payloads decoded ahead (at least two items)
STACK_BYTES = 4 << 20   # a child's item at a level of detail: as many frames as fit (at most STACK_FRAMES)
STACK_FRAMES = 16


def decode_forked(codec: FrameCodec, blocks: list[bytes], stored: Sequence[int], needed: set[int], sideband, path,
                  wanted: Iterable[int] | None = None, level: int = 0) -> Iterator[tuple[int, np.ndarray]] | None:
    """decode_sequence's frames from a frame codec's blocks of the stored frames ``stored``
    (display indices in coding order: stored_span(sideband, needed); needed: frames_needed(sideband,
    wanted)), the blocks decoded (FrameCodec.decode_stack_into, at the level) ahead of this process
    in a child forked now (forked.fork_ahead: the entropy decoding and the synthesis of the next
    frames run there while this process predicts and the caller uses the earlier ones); None
    where it cannot fork (then decode_sequence). The same frames, bit for bit. After the first
    frame (decoded here, before the fork), at a level of detail an item is a run of frames of
    STACK_BYTES at most (10 at level 1, 16 at level 2 of a 257 image; a quarter of the frames at
    most; 3 items ahead) that the wavelet coder synthesizes as one stack, its coarse levels' numpy
    calls shared (at level 0 one frame: the finest level's synthesis is most of the work); a
    damaged block's error then comes at the first frame of its run."""
    types, size = sideband.frame_types, sideband.image.size
    wanted = sorted(set(range(sideband.frames) if wanted is None else wanted))
    items = [(f, block) for f, block in zip(stored, blocks) if f in needed]
    if len(items) < 2 or not can_fork():
        return None
    n = (size - 1) // (1 << level) + 1
    stack = max(1, min(STACK_FRAMES, STACK_BYTES // (3 * n * n * 8), (len(items) - 1) // 4)) if level else 1
    runs = [range(0, 1)] + [range(k, min(k + stack, len(items))) for k in range(1, len(items), stack)]

    def fill(j: int, out: np.ndarray) -> None:
        run = runs[j]
        codec.decode_stack_into([items[k][1] for k in run], size, [types[items[k][0]] != "I" for k in run], level,
                                out[:len(run)], path)

    head = np.empty((1, 3, n, n))
    try:
        fill(0, head)  # here, before the fork: the child shares the codec's tables this builds
    except GvbError:
        return None  # decode_sequence raises it at its frame
    shape = (stack, 3, n, n)
    slots = min(max(AHEAD_BYTES // (head.nbytes * stack), 2), AHEAD_SLOTS if stack == 1 else 3)  # 6 at 257, 2 from 1025
    ahead = fork_ahead(lambda j, out: fill(j + 1, out), len(runs) - 1, shape, np.float64, slots)
    if ahead is None:
        return None
    payloads = itertools.chain([head[0]], (out[i] for j, out in enumerate(ahead, 1) for i in range(len(runs[j]))))
    return _predicted(payloads, ahead, [f for f, _ in items], sideband, wanted, level)


def _predicted(payloads: Iterator[np.ndarray], ahead, frames: list[int], sideband, wanted: list[int],
               level: int) -> Iterator[tuple[int, np.ndarray]]:
    """(display index, reconstruction) of the wanted frames in display order, from the payloads
    (3, n, n) of the stored frames ``frames`` (coding order; each valid until the next is taken):
    an I-frame's copied, a P or B frame predicted from its references plus its payload. ahead
    (forked.Ahead) is closed at the end."""
    coding, types = sideband.coding, sideband.frame_types
    regions = affine_regions(sideband, level)
    last_use = last_uses([(f, coding.references[f]) for f in frames])
    recon: dict[int, np.ndarray] = {}
    ready: dict[int, np.ndarray] = {}
    want, next_out = set(wanted), 0
    try:
        for k, (f, payload) in enumerate(zip(frames, payloads)):
            payload = payload.transpose(1, 2, 0)
            if types[f] == "I":
                rec = np.empty((3,) + payload.shape[:2]).transpose(1, 2, 0)
                rec[...] = payload  # out of the shared slot, which the next frame reuses
            else:
                spec = FrameSpec(f, types[f], tuple(coding.references[f]))
                rec = predict(spec, recon, reference_maps(sideband, f), coding.affine_bits, regions)
                np.rint(rec, out=rec)
                rec += payload
            keep_references(recon, f, rec, last_use, k)
            if f in want:
                ready[f] = rec
            while next_out < len(wanted) and wanted[next_out] in ready:
                yield wanted[next_out], ready.pop(wanted[next_out])
                next_out += 1
    finally:
        ahead.close()


def decode_sequence(payloads: Iterator[Callable[[], np.ndarray]], sideband, path,
                    wanted: Iterable[int] | None = None, level: int = 0) -> Iterator[tuple[int, np.ndarray]]:
    """(display index, reconstructed codes (N, N, 3) float64) in display order; at a level of
    detail the payloads and the frames are that level's (n, n, 3) images.

    payloads: for every stored frame of stored_span(sideband, frames_needed(sideband, wanted)), in
    coding order, a function that decodes it (float64; residual frames with any stored offset
    already removed). Frames in the span that no wanted frame needs are not decoded. wanted:
    display indices to return (default all); e.g. every non-B frame for half the frame rate.
    A P or B frame is predicted from its references on the worker thread that decoded its payload
    (decoded_ahead), as soon as those are reconstructed.
    """
    coding = sideband.coding
    types = sideband.frame_types
    n = sideband.frames
    regions = affine_regions(sideband, level)
    wanted = sorted(set(range(n) if wanted is None else wanted))
    needed = frames_needed(sideband, wanted)
    first, stop = stored_span(sideband, needed)
    span = coding.order[first:stop]
    last_use = last_uses([(f, coding.references[f] if f in needed else ()) for f in span])
    jobs: dict = {}  # display index -> Future of its reconstruction, while a later frame may need it

    def reconstruct(index: int, load: Callable[[], np.ndarray]) -> Callable[[], np.ndarray]:
        if types[index] == "I":
            return load
        spec = FrameSpec(index, types[index], tuple(coding.references[index]))

        def run() -> np.ndarray:
            payload = load()
            refs = {r: jobs[r].result() for r in spec.refs}
            pred = predict(spec, refs, reference_maps(sideband, index), coding.affine_bits, regions)
            np.rint(pred, out=pred)
            pred += payload
            return pred  # np.rint(prediction) + payload

        return run

    ready: dict[int, np.ndarray] = {}
    want = set(wanted)
    next_out = 0
    count = 0
    stored = ((index, reconstruct(index, load)) for index, load in zip(span, payloads))
    for index, rec in decoded_ahead(stored, needed, jobs=jobs):
        count += 1
        for old in [i for i in jobs if last_use.get(i, -1) <= count - 1]:
            del jobs[old]  # no frame after this one refers to it
        if index in want:
            ready[index] = rec
        while next_out < len(wanted) and wanted[next_out] in ready:
            yield wanted[next_out], ready.pop(wanted[next_out])
            next_out += 1
    if count != len(span):
        raise GvbError(f"the track has {first + count} frames, the sideband says {n} (truncated or damaged file)",
                       path)
