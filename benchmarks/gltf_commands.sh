#!/bin/bash
# The three real exporter files of ../shared/data/gltf through the commands a user runs: pack with the input's own
# mesh kept, unpack to glb on that mesh and at level 1, wavelet-auto at 4 bpv (and what gvb info says it chose),
# unpack of that on the input's mesh; exit status, wall seconds, bytes, vertices of the glb files (trimesh).
#   bash benchmarks/gltf_commands.sh [OUT_DIR]        (results: benchmarks/results-gltf-commands.txt)
ROOT=$(cd "$(dirname "$0")/.." && pwd)
G="${GVB:-$ROOT/.venv/bin/gvb}"   # GVB=another gvb (a wrapper that runs another checkout) for a baseline
OUT=${1:-/tmp/gvb-gltf-commands}
rm -rf "$OUT" && mkdir -p "$OUT" && cd "$OUT" || exit 1
timed() { local s; s=$(date +%s.%N); "$@" -q; local rc=$?; echo "rc=$rc $(echo "$(date +%s.%N) - $s" | bc) s"; }
for f in "$ROOT"/../shared/data/gltf/*.gltf; do
  n=$(basename "$f" .gltf)
  echo "$n pack --keep-connectivity: $(timed "$G" pack "$f" --keep-connectivity -o "$n.mkv") $(stat -c %s "$n.mkv") bytes"
  echo "$n unpack --original-connectivity glb: $(timed "$G" unpack "$n.mkv" --original-connectivity --format glb -o "$n-own.glb")"
  echo "$n unpack --level 1 glb: $(timed "$G" unpack "$n.mkv" --level 1 --format glb -o "$n-l1.glb")"
  echo "$n pack -p wavelet-auto --bpv 4: $(timed "$G" pack "$f" -p wavelet-auto --bpv 4 --keep-connectivity -o "$n-auto.mkv") $(stat -c %s "$n-auto.mkv") bytes"
  "$G" info "$n-auto.mkv" | grep -E "^(auto|rate):"
  echo "$n unpack auto --original-connectivity glb: $(timed "$G" unpack "$n-auto.mkv" --original-connectivity --format glb -o "$n-auto-own.glb")"
  "$ROOT/.venv/bin/python" -c "
import sys, trimesh
for p in sys.argv[1:]:
    s = trimesh.load(p, force='scene'); print(p, sum(len(g.vertices) for g in s.geometry.values()), 'vertices')
" "$n-own.glb" "$n-l1.glb" "$n-auto-own.glb"
done
