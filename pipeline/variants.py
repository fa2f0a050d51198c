"""Variants of a sequence: d1/d2/d3 sub-sampling as index lists, and the Gaussian-blurred d2.

A variant never copies unblurred frames: it is a list of rows into a frame store. Its flow pairs
are consecutive entries (rows[i], rows[i+1]), so a dk variant's relative motion spans k frames.
Blurred variants are the only ones with frames of their own (a frame store of the kept frames,
blurred, by default at native resolution before resizing as in the paper).

Index file (JSON)::

    {"08_d2": {"sequence": "08", "variant": "d2", "step": 2, "frames": [0, 2, 4, ...],
               "frame_store": "data/frames/synthetic/08.h5", "blurred": false}, ...}
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io import atomic_path


@dataclass(frozen=True)
class Variant:
    """Every `step`-th frame of a sequence, Gaussian-blurred when `blurred` (the paper's robustness test)."""

    name: str
    step: int
    blurred: bool = False
    label: str = ""

    @property
    def unblurred(self) -> str:
        """The variant whose frames this one keeps: 'd2blur' -> 'd2'."""
        return f"d{self.step}"


VARIANTS: dict[str, Variant] = {v.name: v for v in (
    Variant("d1", 1, label="d1"), Variant("d2", 2, label="d2"), Variant("d3", 3, label="d3"),
    Variant("d2blur", 2, blurred=True, label="d2 + blur"),
)}
BLURRED = tuple(name for name, variant in VARIANTS.items() if variant.blurred)


def variant_record(name: str) -> Variant:
    """The record of a variant name; InputError for an unknown one."""
    if name not in VARIANTS:
        raise InputError(f"unknown variant {name!r} (choose from {', '.join(VARIANTS)})")
    return VARIANTS[name]


def step_of(name: str) -> int:
    """Frame step of a variant name (d1 -> 1, d2blur -> 2)."""
    return variant_record(name).step


def subsample(n_frames: int, step: int, phase: int = 0) -> list[int]:
    """Rows kept by a step-k variant of an n-frame sequence from row `phase` on: phase, phase + k, ..."""
    return list(range(phase, n_frames, step))


def phases(step: int, every_phase: bool) -> range:
    """The starting rows of a step-k training variant: 0 only, or each of 0..k-1 (k times the pairs)."""
    return range(step if every_phase else 1)


def gaussian_blur(image: np.ndarray, radius: int) -> np.ndarray:
    """Gaussian blur with a (2 radius + 1)^2 kernel, sigma from OpenCV's rule for that size.

    The paper blurs with "radius 10": kernel 21x21, sigma = 0.3 (radius - 1) + 0.8 = 3.5 px.
    """
    import cv2

    size = 2 * int(radius) + 1
    return cv2.GaussianBlur(image, (size, size), 0).reshape(image.shape)


def blur_radius(radius: float, reference_width: int, native_width: int, at: str = "native",
                stored_width: int | None = None) -> int:
    """Kernel radius (pixels) of the paper's blur on frames `native_width` px wide.

    `radius` is defined on frames `reference_width` px wide (the paper: 10 at KITTI's 1241 px) and
    scales with the native width, so that every dataset gets the same blur relative to the scene
    (the 620 px synthetic world: 5). at="resized" blurs after resizing to `stored_width` instead, with
    the radius scaled once more to that width.
    """
    native = radius * native_width / reference_width
    if at == "resized":
        native *= (stored_width or native_width) / native_width
    return max(0, round(native))


def group_name(sequence: str, variant: str, phase: int = 0) -> str:
    """'00_d3': a variant's frames from row 0; '00_d3.p1': from row 1 (a training variant's other phases)."""
    return f"{sequence}_{variant}" + (f".p{phase}" if phase else "")


def index_entry(sequence: str, variant: str, frames: Iterable[int], frame_store: Path, phase: int = 0) -> dict:
    entry = {
        "sequence": sequence, "variant": variant, "step": step_of(variant),
        "frames": [int(f) for f in frames], "frame_store": str(frame_store), "blurred": variant in BLURRED,
    }
    return entry | ({"phase": phase} if phase else {})


def build_index(frame_stores: Mapping[str, Path], variants: Mapping[str, Iterable[str]],
                every_phase: Mapping[str, Iterable[str]] | None = None) -> dict:
    """Index of unblurred variants. frame_stores: sequence -> store; variants: variant -> sequences;
    every_phase: variant -> the sequences that also get its groups from rows 1..k-1 (`phases`)."""
    from pipeline.frames import FrameStore

    every_phase = {v: set(s) for v, s in (every_phase or {}).items()}
    index = {}
    for variant, sequences in variants.items():
        if variant in BLURRED:
            raise InputError(f"{variant} is a blurred variant: build it with write_blurred_variant")
        for sequence in sequences:
            if sequence not in frame_stores:
                raise InputError(f"unknown sequence {sequence!r} for variant {variant} (have {sorted(frame_stores)})")
            with FrameStore(frame_stores[sequence]) as store:
                frames = len(store)
            for phase in phases(step_of(variant), sequence in every_phase.get(variant, ())):
                index[group_name(sequence, variant, phase)] = index_entry(
                    sequence, variant, subsample(frames, step_of(variant), phase), frame_stores[sequence], phase)
    return index


def write_index(path: Path, index: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(index, indent=1) + "\n")


def read_index(*paths: Path) -> dict:
    """Merge one or more index files; InputError for a missing or malformed file."""
    index: dict = {}
    for path in paths:
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: variant index not found (run `lsvo variants` first)")
        try:
            index.update(json.loads(path.read_text()))
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not a valid variant index ({exc.msg})") from None
    return index


def select(index: Mapping[str, dict], variants: Iterable[str] | None = None,
           sequences: Iterable[str] | None = None) -> dict:
    """Entries of `index` whose variant and sequence are in the given sets (None = all)."""
    variants = None if variants is None else set(variants)
    sequences = None if sequences is None else set(sequences)
    return {
        name: entry for name, entry in index.items()
        if (variants is None or entry["variant"] in variants) and (sequences is None or entry["sequence"] in sequences)
    }


def write_blurred_variant(out: Path, sequence, frame_store: Path, variant: str, radius: int,
                          at: str = "native") -> dict:
    """Blurred frames of `variant` (e.g. d2blur) of a prepared sequence, as a frame store of its own.

    sequence: the RawSequence the frame store was prepared from (native images are re-read when
    at="native"). Size and colour follow the frame store. Returns the variant's index entry.
    """
    from functools import partial

    from pipeline.frames import FrameStore, write_frame_store

    if variant not in BLURRED:
        raise InputError(f"{variant!r} is not a blurred variant (choose from {', '.join(BLURRED)})")
    with FrameStore(frame_store) as store:
        source_frames = store.frames[subsample(len(store), step_of(variant))]
        height, width = store.size
        color = bool(store.attrs["color"])
    write_frame_store(
        out, sequence, width, height, color, frames=source_frames,
        transform=partial(gaussian_blur, radius=radius), transform_at=at,
        attrs={"variant": variant, "blur_radius": int(radius), "blur_at": at},
    )
    return index_entry(sequence.name, variant, range(len(source_frames)), out)
