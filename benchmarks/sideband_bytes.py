"""What a packed file's sideband holds, in bytes, and what its JSON header takes with this gvb's compact
chart summary (pipeline/pack.py stored_summary: 4 significant digits, per-chart stretch as lists).

    python benchmarks/sideband_bytes.py FILE.mkv [...]

For each file (packed by any gvb): the file's bytes, its header and arrays as stored, the header with
the chart summary stored as this gvb stores it, and each top-level key's share of that header.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

from geovideo_bridge.container.sideband import encode_sideband
from geovideo_bridge.pipeline import read_header
from geovideo_bridge.pipeline.pack import stored_summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    for path in ap.parse_args().files:
        sb = read_header(path)
        header, arrays = encode_sideband(sb)
        compact, _ = encode_sideband(dataclasses.replace(sb, chart=stored_summary(sb.chart)))
        keys = {k: len(json.dumps(v, sort_keys=True, separators=(",", ":"))) for k, v in json.loads(compact).items()}
        size = os.path.getsize(path)
        print(f"{path}: {size} B; sideband {len(header)} B header + {len(arrays)} B arrays "
              f"({100 * (len(header) + len(arrays)) / size:.1f} %); header with the compact chart summary "
              f"{len(compact)} B; by key: " + ", ".join(f"{k} {n}" for k, n in sorted(keys.items(), key=lambda x: -x[1])))


if __name__ == "__main__":
    main()
