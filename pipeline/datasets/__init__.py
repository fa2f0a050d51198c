"""Dataset layouts (KITTI odometry, Malaga 2013), download/import, and the synthetic world."""

from pathlib import Path

from pipeline.datasets.sequence import RawSequence


def open_raw_sequence(layout: str, root: Path, name: str, camera: str = "auto",
                      poses: Path | None = None, dataset: str = "") -> RawSequence:
    """Open sequence `name` of a dataset stored in `layout` ("kitti" or "malaga") under `root`."""
    if layout == "kitti":
        from pipeline.datasets.kitti import open_sequence

        return open_sequence(root, name, camera=camera, dataset=dataset or "kitti")
    if layout == "malaga":
        from pipeline.datasets.malaga import open_malaga_sequence

        return open_malaga_sequence(root, name, poses_dir=poses, camera=camera)
    raise ValueError(f"unknown dataset layout {layout!r} (kitti or malaga)")
