"""Installed versions of the libraries that decide the pipeline's numbers, for the report.

Read from the installed distributions' metadata (importlib.metadata): nothing heavy is imported, so
recording them costs milliseconds. A library that is not installed reads "not installed".
"""

from __future__ import annotations

import platform
from importlib import metadata

# report key -> distributions that provide it, the first one installed wins (cv2 comes from any of
# OpenCV's wheels; the project depends on the headless one).
DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "numpy": ("numpy",),
    "torch": ("torch",),
    "zarr": ("zarr",),
    "numcodecs": ("numcodecs",),
    "dask": ("dask",),
    "distributed": ("distributed",),
    "opencv": ("opencv-python-headless", "opencv-python", "opencv-contrib-python-headless",
               "opencv-contrib-python"),
    "numba": ("numba",),
    "h5py": ("h5py",),
    "dvc": ("dvc",),
    "evo": ("evo",),
}

NOT_INSTALLED = "not installed"


def _version(names: tuple[str, ...]) -> str:
    for name in names:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return NOT_INSTALLED


def library_versions() -> dict[str, str]:
    """{"python": "3.11.7", "numpy": "2.4.6", "torch": "2.13.0+cpu", ...}: python, then DISTRIBUTIONS' keys."""
    return {"python": platform.python_version(), **{key: _version(names) for key, names in DISTRIBUTIONS.items()}}
