"""Where the benchmarks that need real KITTI frames find them; nothing outside the repository is assumed.

Looked for, in order: the folder in $LSVO_REAL_KITTI (when set, nothing else is looked at),
data/raw/kitti-mini (what `lsvo download kitti ... --frames 300` builds), and the reference copy
../shared/reference/kitti_mini beside the checkout, where there is one. Each is a KITTI layout
holding sequences/00/image_0 (grey left camera) and poses/00.txt. Without any, a benchmark prints
one `skip:` line naming the paths and how to get the frames, and exits 0.
"""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = "LSVO_REAL_KITTI"
SEQUENCE, CAMERA = "00", "image_0"
GET = (f"lsvo download kitti --source <your KITTI copy> --sequences {SEQUENCE} --frames 300 --camera {CAMERA} "
       "--target data/raw/kitti-mini")


def candidates() -> list[Path]:
    if os.environ.get(ENV):
        return [Path(os.environ[ENV])]
    return [ROOT / "data" / "raw" / "kitti-mini", ROOT.parent / "shared" / "reference" / "kitti_mini"]


def real_kitti() -> Path | None:
    """The first candidate holding sequence 00's grey frames and poses, else None."""
    return next((root for root in candidates() if (root / "sequences" / SEQUENCE / CAMERA).is_dir()
                 and (root / "poses" / f"{SEQUENCE}.txt").is_file()), None)


def skip_line(bench: str) -> str:
    paths = ", ".join(str(p) for p in candidates())
    return f"skip: {bench}: no real KITTI frames at {paths}; get them with `{GET}` (or set {ENV})"


def require_real_kitti(bench: str) -> Path:
    """The real frames' root, or print the skip line and exit 0 (a skipped benchmark is no failure)."""
    root = real_kitti()
    if root is None:
        print(skip_line(bench), flush=True)
        raise SystemExit(0)
    return root
