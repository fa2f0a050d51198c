"""Typed view of `params.yaml`: parsed once into frozen sections and validated before any work.

A value written as ``{quick: A, paper: B}`` resolves to the active profile's entry; every profile
is validated, not only the active one. Defaults live in params.yaml alone: every field below is
required there, except those typed ``X | None``, which may be left out (None). A bad value stops
with one line naming the file and the key, e.g.
``params.yaml: train.lsvo.beta: expected a number, got 'abc'``, and an unknown key suggests the
nearest valid one. Only stages and the CLI call this; library functions take plain values.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Union

from pipeline.errors import InputError
from pipeline.flow import METHODS
from pipeline.models import ARCHS, Arch

PROFILES = ("quick", "study", "paper")
Profile = Literal["quick", "study", "paper"]
FALLBACK = {"study": "quick"}  # a {quick: ..., paper: ...} value without a study entry gives study the quick one
STUDY_SEEDS = 3  # the study profile's spread rests on at least this many training seeds
# Names from the registries: flow.methods lists the methods computed by the `flow` stage (one from weights
# has stages of its own that depend on its checkpoint), train.flows any method's stores.
CHECKPOINT_METHODS = tuple(name for name, method in METHODS.items() if method.checkpoint)
FlowMethod = Literal[tuple(name for name in METHODS if name not in CHECKPOINT_METHODS)]
TrainedFlow = Literal[tuple(METHODS)]
Schedule = Literal["constant", "cosine"]


def resolve(value: Any, profile: str) -> Any:
    """Replace every {quick: ..., paper: ...} mapping by its `profile` entry (study: its quick entry when
    it has none), recursively."""
    if isinstance(value, dict):
        if value and set(value) <= set(PROFILES):
            chosen = profile if profile in value else FALLBACK.get(profile)
            if chosen not in value:
                raise ValueError(f"no {profile!r} value in {value}")
            return resolve(value[chosen], profile)
        return {k: resolve(v, profile) for k, v in value.items()}
    if isinstance(value, list):
        return [resolve(v, profile) for v in value]
    return value


def has_profile_values(value: Any) -> bool:
    """Whether `value` holds a {quick: ..., paper: ...} mapping anywhere (its stage then depends on `profile`)."""
    if isinstance(value, dict):
        return (bool(value) and set(value) <= set(PROFILES)) or any(has_profile_values(v) for v in value.values())
    if isinstance(value, list):
        return any(has_profile_values(v) for v in value)
    return False


# --- sections -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Dataset:
    """One entry of `datasets`: where its sequences come from and how they are split and sized."""

    source: str                       # synthetic | download | a folder holding a local copy
    sequences: list[str]
    train: list[str]
    validation: list[str]             # held out of training, scored every epoch; never a test sequence
    test: list[str]
    resolution: tuple[int, int]       # network input width, height (frames are resized to it)
    color: bool
    camera: str
    layout: Literal["kitti", "malaga"]
    poses: str | None = None          # Malaga: folder of user-supplied KITTI-format NN.txt
    frames: int | None = None         # import only the first N frames of each sequence
    name: str = dataclasses.field(default="", metadata={"from_key": True})

    @property
    def width(self) -> int:
        return self.resolution[0]

    @property
    def height(self) -> int:
        return self.resolution[1]


@dataclass(frozen=True)
class Synth:
    frames: int                       # per sequence, unless sequence_frames names it
    sequence_frames: dict[str, int]   # per-sequence exceptions: test sequences long enough for 100..800 m
    width: int
    height: int
    seed: int
    workers: int
    balance_turns: bool               # render some training drives mirrored so their net turns cancel

    def frames_of(self, sequence: str) -> int:
        """Frames rendered for `sequence`."""
        return self.sequence_frames.get(sequence, self.frames)

    def mirrored(self, train: Sequence[str]) -> frozenset[str]:
        """The training drives rendered mirrored (`synthetic.turn_balanced`) with balance_turns, else none;
        validation and test drives are never mirrored: they stay drawn like each other."""
        if not self.balance_turns:
            return frozenset()
        from pipeline.datasets.synthetic import net_turn_deg, sequence_trajectory, turn_balanced

        return turn_balanced({name: net_turn_deg(sequence_trajectory(name, self.frames_of(name), self.seed))
                              for name in train})


@dataclass(frozen=True)
class Blur:
    radius: float                     # at frames reference_width px wide; scaled to each dataset's width
    reference_width: int
    at: Literal["native", "resized"]


@dataclass(frozen=True)
class Flow:
    methods: list[FlowMethod]
    chunk: int
    dtype: Literal["int16", "float16"]
    scheduler: str | None = None
    # each registered method's settings under its own key (flow.bf, flow.flownet), of its record's type
    settings: dict[str, Any] = dataclasses.field(default_factory=dict,
                                                 metadata={"keys_from": METHODS, "record_type": "settings"})

    def method_params(self, method: str) -> dict:
        """The settings of one flow method as the flow store records them ({} for a method without)."""
        return dataclasses.asdict(self.settings[method]) if method in self.settings else {}


@dataclass(frozen=True)
class FlowNetPretrain:
    weights: Literal["pretrain", "import"]
    variant: Literal["S", "C"]
    width: float
    steps: int
    batch_size: int
    lr: float
    lr_schedule: Schedule
    input_hw: tuple[int, int]         # training input (H, W), multiples of 64
    driving_fraction: float
    driving_pairs: int
    seed: int
    chairs_pairs: int | None = None


@dataclass(frozen=True)
class Network:
    """The training recipe of one architecture."""

    epochs: int
    batch_size: int
    lr: float
    lr_schedule: Schedule
    beta: float
    pose_loss: Literal["paper", "published"]
    flow_weight: float | None = None            # LS-VO only: lambda of pose + lambda * flow
    flow_loss: Literal["signed", "clipped"] | None = None


@dataclass(frozen=True)
class Train:
    flows: list[TrainedFlow]          # flow stores the networks train on (one column each in the report)
    archs: list[Arch]
    seeds: list[int]                  # one training run per seed (a DVC matrix axis)
    encoding: dict[str, Literal["raw", "color"]]   # per trained flow
    flow_scale: float
    color_max_norm: float
    rotation: Literal["euler", "quaternion"]
    buffer_chunks: int | None        # stored chunks shuffled together; None: the whole training set
    precision: Literal["auto", "float32", "bfloat16", "float16"]
    network: Literal["ours", "published"]
    mirror: dict[str, bool]           # per trained flow: mirror half the training pairs left-right
    phases: Literal["first", "all"]   # a step-k training variant's groups: from frame 0 only, or from each of 0..k-1
    checkpoint_seconds: float
    # one recipe per registered network, each under its own key (train.lsvo, train.stvo): a new network's
    # record brings its key, no field here
    recipes: dict[str, Network] = dataclasses.field(default_factory=dict, metadata={"keys_from": ARCHS})


@dataclass(frozen=True)
class Ground:
    min_row: float
    min_parallax_deg: float
    tolerance: float
    min_points: int
    min_inlier_fraction: float
    pitch_deg: float
    pitch_warmup: int
    pitch_min_points: int
    max_tilt_deg: float
    iterations: int


@dataclass(frozen=True)
class GeometricVo:
    max_features: int
    min_distance: int
    quality: float
    redetect_below: int
    klt_window: int
    klt_levels: int
    klt_iterations: int
    fb_threshold: float
    ransac_threshold: float
    ransac_prob: float
    min_tracks: int
    min_inliers: int
    max_rotation_deg: float
    static_flow_px: float
    max_failed_run: int
    max_failed_fraction: float
    scale_window: int
    seed: int
    ground: Ground


@dataclass(frozen=True)
class Baseline:
    camera_height: float
    scale: Literal["ground", "gt"]
    vo: GeometricVo


@dataclass(frozen=True)
class Evaluate:
    mode: Literal["float64", "devkit"]


@dataclass(frozen=True)
class Build:
    """The graph's shape: dvc.yaml's matrices read these lists as written (DVC cannot resolve profile
    values), so `Params.load` checks them against the active profile's settings."""

    datasets: list[str]               # datasets whose raw data, frames, variants and flow stores are built
    flownet_pretraining: list[Literal["synthetic"]]   # [synthetic] while flownet.weights is pretrain, else []


@dataclass(frozen=True)
class Params:
    """All of params.yaml, resolved for `profile`."""

    dataset: str                      # the dataset flow, prediction and evaluation run on
    train_dataset: str                # the dataset the networks train on
    profile: Profile
    build: Build
    datasets: dict[str, Dataset]
    synth: Synth
    blur: Blur
    flow: Flow
    flownet: FlowNetPretrain
    train: Train
    baseline: Baseline
    evaluate: Evaluate

    @classmethod
    def load(cls, path: str | Path = "params.yaml") -> Params:
        """Parse and validate `path` for its own profile (every profile is checked)."""
        import yaml

        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: params file not found (run from the project root)")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as error:
            raise InputError(f"{path}: not valid YAML ({str(error).splitlines()[0]})") from None
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a mapping of sections")
        profile = data.get("profile")
        if profile not in PROFILES:
            raise InputError(f"{path}: profile: expected one of {', '.join(PROFILES)}, got {profile!r}")
        parsed = {name: _parse_profile(cls, data, name, path) for name in PROFILES}
        if profile == "study" and len(parsed[profile].train.seeds) < STUDY_SEEDS:
            raise InputError(f"{path}: train.seeds: the study profile needs at least {STUDY_SEEDS} seeds, got "
                             f"{parsed[profile].train.seeds} (`make study` sets them)")
        active = dataclasses.replace(parsed[profile], profile=profile)
        _check_build(active, path)
        return active

    def spec(self, name: str | None = None) -> Dataset:
        """The dataset `name` (default: the active `dataset`)."""
        name = name or self.dataset
        if name not in self.datasets:
            raise InputError(f"unknown dataset {name!r}{_suggest(name, self.datasets)}: the datasets of params.yaml "
                             f"are {', '.join(self.datasets)}")
        return self.datasets[name]

    @property
    def test_data(self) -> Dataset:
        """The dataset flow, prediction and evaluation run on."""
        return self.spec(self.dataset)

    @property
    def train_data(self) -> Dataset:
        """The dataset the networks train on."""
        return self.spec(self.train_dataset)

    def network(self, arch: str) -> Network:
        """The training recipe of a network (params.yaml's train.<arch>)."""
        return self.train.recipes[arch]


def plain(value: Any) -> Any:
    """Typed params as plain YAML values, key for key as params.yaml writes them (tuples as lists; a
    registry-keyed field such as `Train.recipes` as its keys train.lsvo, train.stvo)."""
    if dataclasses.is_dataclass(value):
        out = {}
        for f in dataclasses.fields(value):
            item = plain(getattr(value, f.name))
            if "keys_from" in f.metadata:
                out.update(item)
            else:
                out[f.name] = item
        return out
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def _parse_profile(cls: type, data: dict, profile: str, path: Path) -> Params:
    try:
        resolved = resolve(data, profile)
    except ValueError as error:
        raise InputError(f"{path}: {error}") from None
    params = _convert(cls, resolved, "", path)
    for key in ("dataset", "train_dataset"):
        name = getattr(params, key)
        if name not in params.datasets:
            raise InputError(f"{path}: {key}: unknown dataset {name!r}{_suggest(name, params.datasets)}")
    stored = set(params.flow.methods) | set(CHECKPOINT_METHODS)
    for flow in params.train.flows:
        if flow not in stored:
            raise InputError(f"{path}: train.flows: {flow!r} has no flow stores: add it to flow.methods too")
        for key in ("encoding", "mirror"):
            if flow not in getattr(params.train, key):
                raise InputError(f"{path}: train.{key}: no entry for the trained flow {flow!r}")
    for name, spec in params.datasets.items():
        unknown = sorted(set(spec.train + spec.validation + spec.test) - set(spec.sequences))
        if unknown:
            raise InputError(f"{path}: datasets.{name}: train/validation/test sequences {', '.join(unknown)} "
                             "not in its sequences")
        shared = sorted((set(spec.train) | set(spec.test)) & set(spec.validation) | set(spec.train) & set(spec.test))
        if shared:
            raise InputError(f"{path}: datasets.{name}: sequences {', '.join(shared)} in two of train/validation/test")
    test, trained = params.test_data, params.train_data
    if test.resolution != trained.resolution:
        raise InputError(f"{path}: datasets.{test.name}.resolution: {list(test.resolution)} differs from the "
                         f"networks' training resolution {list(trained.resolution)} (datasets.{trained.name})")
    return params


def _check_build(params: Params, path: Path) -> None:
    """`build` holds every dataset the active profile reads and the FlowNet pretraining it runs."""
    for i, name in enumerate(params.build.datasets):
        if name not in params.datasets:
            _fail(path, f"build.datasets[{i}]", f"unknown dataset {name!r}{_suggest(name, params.datasets)}")
    pretrains = params.flownet.weights == "pretrain"
    reasons: dict[str, str] = {}
    for key in ("dataset", "train_dataset"):
        name = getattr(params, key)
        reasons[name] = f"{reasons[name]}, {key}" if name in reasons else key
    if pretrains:
        reasons.setdefault("synthetic", "FlowNet pretrains on its training sequences (flownet.weights: pretrain)")
    missing = [name for name in reasons if name not in params.build.datasets]
    if missing:
        wanted = params.build.datasets + missing
        _fail(path, "build.datasets", f"{', '.join(f'{n} ({reasons[n]})' for n in missing)} not built: write "
                                      f"build.datasets: [{', '.join(wanted)}]")
    expected = ["synthetic"] if pretrains else []
    if params.build.flownet_pretraining != expected:
        why = "pretrain" if pretrains else "import (the imported checkpoint is used as it is)"
        _fail(path, "build.flownet_pretraining", f"expected [{', '.join(expected)}] under profile {params.profile} "
                                                 f"(flownet.weights: {why}), got {params.build.flownet_pretraining}")


def _suggest(key: str, valid) -> str:
    close = difflib.get_close_matches(str(key), [str(v) for v in valid], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _fail(path: Path, where: str, message: str) -> typing.NoReturn:
    raise InputError(f"{path}: {where}: {message}")


def _describe(tp: Any) -> str:
    names = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}
    if tp in names:
        return names[tp]
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(str(a) for a in typing.get_args(tp))
    if origin in (list, tuple):
        return "a list"
    return "a mapping"


def _convert(tp: Any, value: Any, where: str, path: Path) -> Any:
    """`value` checked against the type `tp` (dataclass, list, tuple, dict, Literal, scalar, X | None)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, where, path)
    if dataclasses.is_dataclass(tp):
        return _dataclass(tp, value, where, path)
    if origin is Literal:
        if value not in args:
            _fail(path, where, f"expected one of {', '.join(str(a) for a in args)}, got {value!r}"
                               f"{_suggest(value, args) if isinstance(value, str) else ''}")
        return value
    if origin is list:
        if not isinstance(value, list):
            _fail(path, where, f"expected a list, got {value!r}")
        return [_convert(args[0], v, f"{where}[{i}]", path) for i, v in enumerate(value)]
    if origin is tuple:
        if not isinstance(value, list) or len(value) != len(args):
            _fail(path, where, f"expected a list of {len(args)} values, got {value!r}")
        return tuple(_convert(a, v, f"{where}[{i}]", path) for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict:
        if not isinstance(value, dict):
            _fail(path, where, f"expected a mapping, got {value!r}")
        if dataclasses.is_dataclass(args[1]):
            return {k: _dataclass(args[1], v, f"{where}.{k}", path, key=k) for k, v in value.items()}
        return {k: _convert(args[1], v, f"{where}.{k}", path) for k, v in value.items()}
    ok = {bool: isinstance(value, bool), int: isinstance(value, int) and not isinstance(value, bool),
          float: isinstance(value, (int, float)) and not isinstance(value, bool), str: isinstance(value, str)}
    if not ok.get(tp, False):
        _fail(path, where, f"expected {_describe(tp)}, got {value!r}")
    return float(value) if tp is float else value


def _dataclass(cls: type, value: Any, where: str, path: Path, key: str = "") -> Any:
    if not isinstance(value, dict):
        _fail(path, where or "params", f"expected a mapping, got {value!r}")
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if not f.metadata.get("from_key")]
    keyed = [f for f in fields if "keys_from" in f.metadata]  # a registry's names, each a key of its own
    names = [f.name for f in fields if f not in keyed] + [k for f in keyed for k in f.metadata["keys_from"]]
    for name in value:
        if name not in names:
            _fail(path, f"{where}.{name}".lstrip("."), f"unknown key{_suggest(name, names)}")
    values = {}
    for f in keyed:  # the type of each key: its record's `record_type` attribute, else the dict's value type
        registry, record_type = f.metadata["keys_from"], f.metadata.get("record_type")
        values[f.name] = {}
        for k in registry:
            here = f"{where}.{k}".lstrip(".")
            inner = getattr(registry[k], record_type) if record_type else typing.get_args(hints[f.name])[1]
            if inner is None:  # a record without settings: nothing, or an empty mapping
                if value.get(k) not in (None, {}):
                    _fail(path, here, f"expected no settings ({k} has none), got {value[k]!r}")
                continue
            if k not in value:
                _fail(path, here, "missing")
            values[f.name][k] = _convert(inner, value[k], here, path)
    for f in fields:
        if f in keyed:
            continue
        here = f"{where}.{f.name}".lstrip(".")
        if f.name not in value:
            if f.default is dataclasses.MISSING:
                _fail(path, here, "missing")
            continue
        values[f.name] = _convert(hints[f.name], value[f.name], here, path)
    if any(f.metadata.get("from_key") for f in dataclasses.fields(cls)):
        values["name"] = key
    return cls(**values)
