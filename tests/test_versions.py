"""pipeline.versions: the library versions the report records."""

from __future__ import annotations

import platform

import numpy as np

from pipeline import versions

KEYS = ["python", "numpy", "torch", "zarr", "numcodecs", "dask", "distributed", "opencv", "numba",
        "h5py", "dvc", "evo"]


def test_library_versions_keys_and_numpy() -> None:
    got = versions.library_versions()
    assert list(got) == KEYS
    assert got["numpy"] == np.__version__
    assert got["python"] == platform.python_version()
    assert all(isinstance(v, str) and v for v in got.values())


def test_missing_library_reads_not_installed(monkeypatch) -> None:
    monkeypatch.setitem(versions.DISTRIBUTIONS, "evo", ("no-such-distribution-lsvo",))
    assert versions.library_versions()["evo"] == versions.NOT_INSTALLED
