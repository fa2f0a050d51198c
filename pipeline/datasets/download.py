"""Download and import of datasets: resumable HTTP, checksum manifest, safe extraction, KITTI.

The machinery (``fetch``, ``extract_archive``, ``install_archive``, ``check_images``) is shared by
KITTI (here) and Malaga (`pipeline.datasets.malaga`). Only the standard library talks to the
network (urllib), so downloading adds no dependency.

KITTI odometry archives (https://www.cvlibs.net/datasets/kitti/eval_odometry.php, CC BY-NC-SA 3.0),
served from the public mirror ``KITTI_BASE_URL``; each unpacks under ``dataset/``:

=========================  =========  ====================================================
archive                    published  contents
=========================  =========  ====================================================
data_odometry_gray.zip     22 GB      sequences/NN/image_0, image_1, times.txt, calib.txt
data_odometry_color.zip    65 GB      sequences/NN/image_2, image_3, times.txt, calib.txt
data_odometry_calib.zip    1 MB       sequences/NN/calib.txt (P0-P3 and Tr), times.txt
data_odometry_poses.zip    4 MB       poses/00.txt .. poses/10.txt
=========================  =========  ====================================================

There is no separate timestamps archive: times.txt ships with calib and with the image archives.
KITTI publishes no checksums and only rounded sizes, so a download is verified against the size the
server announces, and its sha256 is computed and recorded in ``<target>/download_manifest.json`` on
first download (trust on first use); a later download of the same archive must match that digest.
"""

from __future__ import annotations

import contextlib
import http.client
import json
import os
import posixpath
import re
import shutil
import stat
import tarfile
import time
import urllib.error
import urllib.request
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path, PurePosixPath

from pipeline.datasets import kitti
from pipeline.datasets.sequence import RawSequence, check_image_end, read_image
from pipeline.errors import InputError
from pipeline.io import atomic_path, interactive, remove_path, sha256_file

KITTI_BASE_URL = "https://s3.eu-central-1.amazonaws.com/avg-kitti/"
# part -> (archive name, size as published); listed in extraction order: the calib archive's
# calib.txt (with Tr) replaces the image archives' copy.
KITTI_ARCHIVES = {
    "gray": ("data_odometry_gray.zip", "22 GB"),
    "color": ("data_odometry_color.zip", "65 GB"),
    "calib": ("data_odometry_calib.zip", "1 MB"),
    "poses": ("data_odometry_poses.zip", "4 MB"),
}
MANIFEST = "download_manifest.json"
CHUNK = 1 << 20

# An archive member's place: (key: the sequence it belongs to, unit: the layout entry installed as
# a whole, path: where it is written), all relative to the target folder.
MemberPlace = tuple[str, str, str]


class _Interrupted(Exception):
    """A transfer that ended early; `fetch` retries it."""


# ---------------------------------------------------------------------------------------- fetch

def progress_enabled(requested: bool) -> bool:
    """Progress bars only for a person watching: never with CI=true or when stderr is not a TTY."""
    return requested and interactive()


@contextlib.contextmanager
def _progress(show: bool, description: str, total: int | None, done: int) -> Iterator[Callable[[int], None]]:
    if not progress_enabled(show):
        yield lambda n: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn, TransferSpeedColumn

    columns = (TextColumn("{task.description}"), BarColumn(), DownloadColumn(), TransferSpeedColumn(),
               TimeRemainingColumn())
    with Progress(*columns, console=Console(stderr=True)) as bar:
        task = bar.add_task(description, total=total, completed=done)
        yield lambda n: bar.advance(task, n)




def _transfer(url: str, part: Path, show: bool, timeout: float) -> None:
    """Grow `part` to the whole of `url` (HTTP Range from its current size); _Interrupted if cut short."""
    offset = part.stat().st_size if part.exists() else 0
    headers = {"User-Agent": "lsvo-pipeline"} | ({"Range": f"bytes={offset}-"} if offset else {})
    try:
        response = urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=timeout)
    except urllib.error.HTTPError as exc:
        if exc.code == 416 and offset:  # nothing left to send: complete, or a stale larger part
            match = re.fullmatch(r"bytes \*/(\d+)", exc.headers.get("Content-Range", ""))
            if match and int(match[1]) == offset:
                return
            part.unlink()
            raise _Interrupted(f"stale partial file of {offset} bytes discarded") from None
        if exc.code >= 500:
            raise _Interrupted(f"HTTP {exc.code} {exc.reason}") from None
        raise InputError(f"{url}: HTTP {exc.code} {exc.reason}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise _Interrupted(str(getattr(exc, "reason", exc))) from None
    with response:
        match = re.fullmatch(r"bytes (\d+)-\d+/(\d+)", response.headers.get("Content-Range", ""))
        if response.status == 206:
            if not (offset and match and int(match[1]) == offset):
                part.unlink(missing_ok=True)
                raise _Interrupted(f"unexpected range {response.headers.get('Content-Range')!r}; restarting")
            mode, total = "ab", int(match[2])
        else:  # the server ignored Range (200): restart the part file cleanly
            offset, mode = 0, "wb"
            length = response.headers.get("Content-Length")
            total = int(length) if length is not None else None
        try:
            with open(part, mode) as out, _progress(show, Path(url).name, total, offset) as advance:
                while block := response.read(CHUNK):
                    out.write(block)
                    advance(len(block))
        except (OSError, http.client.HTTPException) as exc:
            raise _Interrupted(str(exc)) from None
    size = part.stat().st_size
    if total is not None and size != total:
        if size > total:
            part.unlink()
        raise _Interrupted(f"got {size} of {total} bytes")


def fetch(url: str, dest: Path, *, sha256: str | None = None, progress: bool = True, retries: int = 3,
          timeout: float = 60.0) -> str:
    """Download `url` to `dest`, resuming an earlier attempt; return the file's sha256.

    The transfer grows ``<dest>.part`` and resumes it with an HTTP Range request; a server that
    ignores Range answers 200 and the part file restarts from zero. An interrupted transfer is
    retried `retries` times, then InputError is raised and the part file is kept for the next call.
    The finished file must have the size the server announced and, when `sha256` is given, that
    digest: on a mismatch the file is deleted and InputError names it and both digests. Only a
    verified file is renamed to `dest`.
    """
    dest = Path(dest)
    part = dest.with_name(dest.name + ".part")
    if not dest.is_file():
        dest.parent.mkdir(parents=True, exist_ok=True)
        for attempt in range(retries + 1):
            try:
                _transfer(url, part, progress, timeout)
                break
            except _Interrupted as exc:
                if attempt == retries:
                    raise InputError(f"{part}: download of {url} interrupted ({exc}) after {retries + 1} tries; "
                                     "run again to resume") from None
                time.sleep(attempt)
    candidate = dest if dest.is_file() else part
    digest = sha256_file(candidate)
    if sha256 is not None and digest != sha256:
        candidate.unlink()
        raise InputError(f"{dest}: sha256 mismatch: expected {sha256}, got {digest} (file deleted)")
    os.replace(candidate, dest)
    return digest


# ------------------------------------------------------------------------------------ extract

def _escapes(path: str) -> bool:
    normal = posixpath.normpath(path)
    return normal == ".." or normal.startswith("../")


def _check_member(archive: Path, name: str, link: str | None = None, hardlink: bool = False) -> None:
    """InputError for a member that would land outside the extraction folder (zip/tar slip)."""
    path = name.replace("\\", "/")
    if PurePosixPath(path).is_absolute() or re.match(r"[A-Za-z]:", path) or ".." in PurePosixPath(path).parts:
        raise InputError(f"{archive}: refusing member {name!r}: its path escapes the extraction folder")
    if link is not None:
        target = link.replace("\\", "/")
        base = "" if hardlink else posixpath.dirname(path)
        if PurePosixPath(target).is_absolute() or _escapes(posixpath.join(base, target)):
            raise InputError(f"{archive}: refusing link {name!r} -> {link!r}: it points outside the extraction folder")


def _zip_link(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> str | None:
    return archive.read(info).decode() if stat.S_ISLNK(info.external_attr >> 16) else None


def list_members(archive: Path) -> list[str]:
    """Member names of a zip or tar archive (any compression); InputError if it is neither."""
    try:
        if zipfile.is_zipfile(archive):
            with zipfile.ZipFile(archive) as zf:
                return zf.namelist()
        with tarfile.open(archive) as tf:
            return tf.getnames()
    except (OSError, zipfile.BadZipFile, tarfile.TarError) as exc:
        raise InputError(f"{archive}: not a readable zip or tar archive ({exc})") from None


def extract_archive(archive: Path, dest: Path, rename: Callable[[str], str | None]) -> None:
    """Extract the members of a zip or tar archive that `rename` maps to a relative path under `dest`.

    Every member is checked before anything is written, also those not extracted: an absolute
    name, a ``..`` component, a link pointing outside the archive's tree or a device file refuses
    the whole archive with an InputError naming the archive and the member. Corrupt data (zip CRC)
    raises InputError too; the caller extracts into a staging folder it removes on error.
    """
    archive, dest = Path(archive), Path(dest)
    try:
        if zipfile.is_zipfile(archive):
            with zipfile.ZipFile(archive) as zf:
                infos = zf.infolist()
                for info in infos:
                    _check_member(archive, info.filename, _zip_link(zf, info))
                for info in infos:
                    new = rename(info.filename)
                    if new is None or info.is_dir():
                        continue
                    out = dest / new
                    out.parent.mkdir(parents=True, exist_ok=True)
                    if (link := _zip_link(zf, info)) is not None:
                        os.symlink(link, out)
                        continue
                    with zf.open(info) as src, open(out, "wb") as dst:
                        shutil.copyfileobj(src, dst, CHUNK)
            return
        with tarfile.open(archive) as tf:
            members = tf.getmembers()
            for member in members:
                if not (member.isreg() or member.isdir() or member.issym() or member.islnk()):
                    raise InputError(f"{archive}: refusing member {member.name!r}: not a regular file, folder or link")
                _check_member(archive, member.name, member.linkname if member.issym() or member.islnk() else None,
                              hardlink=member.islnk())
            for member in members:
                new = rename(member.name)
                if new is None:
                    continue
                link = rename(member.linkname) if member.islnk() else member.linkname
                tf.extract(member.replace(name=new, linkname=link or "", deep=False), dest, filter="data")
    except (OSError, EOFError, zipfile.BadZipFile, tarfile.TarError) as exc:
        raise InputError(f"{archive}: corrupt or unreadable archive ({exc})") from None


# ------------------------------------------------------------------------------------ install

@contextlib.contextmanager
def staging(target: Path) -> Iterator[Path]:
    """A temporary folder inside `target` (same file system, so installing is a rename), always removed."""
    target = Path(target)
    target.mkdir(parents=True, exist_ok=True)
    tmp = target / f".staging-{os.getpid()}"
    remove_path(tmp)
    tmp.mkdir()
    try:
        yield tmp
    finally:
        remove_path(tmp)


def install(staged: Path, target: Path, units: Iterable[str]) -> None:
    """Move each staged unit (a relative path) to the same place under `target`, replacing what is there.

    A symlink in the way is unlinked, never followed: linked sources are not touched.
    """
    for unit in units:
        final = Path(target) / unit
        final.parent.mkdir(parents=True, exist_ok=True)
        remove_path(final)
        os.replace(Path(staged) / unit, final)


def read_manifest(target: Path) -> dict:
    path = Path(target) / MANIFEST
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None


def write_manifest(target: Path, manifest: dict) -> None:
    with atomic_path(Path(target) / MANIFEST) as tmp:
        tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def _installed(entry: dict, wanted: set[str] | None, target: Path) -> bool:
    if "contains" not in entry:
        return False
    want = set(entry["contains"]) if wanted is None else wanted & set(entry["contains"])
    return want <= set(entry["extracted"]) and all((target / unit).exists() for unit in entry["installed"])


def install_archive(target: Path, url: str, place: Callable[[str], MemberPlace | None], wanted: set[str] | None, *,
                    progress: bool = True, retries: int = 3, keep_archives: bool = False) -> list[str]:
    """Download the archive at `url` into ``<target>/archives``, verify it and install its members.

    place(member name) -> (key, unit, path) or None to skip the member; only members whose key is in
    `wanted` (all when None) are extracted. The manifest ``<target>/download_manifest.json`` records
    per archive its url, size, sha256 (checked on any later download), the keys it contains and
    those extracted; an archive whose wanted keys are already installed is not downloaded again.
    Extraction goes to a staging folder and each unit is renamed into place, so a refused or corrupt
    archive installs nothing (and is deleted, with its manifest entry). Returns the keys installed.
    """
    target = Path(target)
    name = posixpath.basename(url)
    manifest = read_manifest(target)
    entry = manifest.get(name, {})
    if _installed(entry, wanted, target):
        return sorted(set(entry["extracted"]) & (wanted or set(entry["extracted"])))
    path = target / "archives" / name
    digest = fetch(url, path, sha256=entry.get("sha256"), progress=progress, retries=retries)
    entry = {**entry, "url": url, "bytes": path.stat().st_size, "sha256": digest}
    manifest[name] = entry
    write_manifest(target, manifest)
    try:
        places = {member: p for member in list_members(path) if (p := place(member)) is not None}
        chosen = {member: p for member, p in places.items() if wanted is None or p[0] in wanted}
        with staging(target) as tmp:
            extract_archive(path, tmp, lambda member: chosen[member][2] if member in chosen else None)
            units = sorted({unit for _, unit, _ in chosen.values()})
            install(tmp, target, units)
    except InputError:
        path.unlink()
        del manifest[name]
        write_manifest(target, manifest)
        raise
    keys = sorted({key for key, _, _ in chosen.values()})
    entry["contains"] = sorted({key for key, _, _ in places.values()})
    entry["extracted"] = sorted(set(entry.get("extracted", [])) | set(keys))
    entry["installed"] = sorted(set(entry.get("installed", [])) | set(units))
    write_manifest(target, manifest)
    if not keep_archives:
        path.unlink()
    return keys


# ------------------------------------------------------------------------------------- checks

def check_images(paths: Sequence[Path]) -> None:
    """Cheap integrity check of every image file: readable, non-empty, ending with its format's end
    marker (PNG IEND chunk, JPEG EOI) so truncated copies are caught; the first and last images are
    also decoded. InputError names the first bad file."""
    for path in paths:
        try:
            with open(path, "rb") as f:
                size = f.seek(0, os.SEEK_END)
                f.seek(max(0, size - 64))
                tail = f.read()
        except OSError as exc:
            raise InputError(f"{path}: cannot read image ({exc.strerror})") from None
        check_image_end(path, tail if size else b"")
    for path in dict.fromkeys((paths[0], paths[-1])):
        read_image(path, color=False)


def sequence_ids(requested: Iterable[str | int] | None, known: Sequence[str], what: str) -> list[str] | None:
    """Normalise ids to two digits ("7" -> "07"); InputError for an id not in `known`."""
    if requested is None:
        return None
    ids = []
    for value in requested:
        text = str(value).strip()
        normal = f"{int(text):02d}" if text.isdigit() else text
        if normal not in known:
            raise InputError(f"unknown {what} id {text!r} (known: {known[0]}..{known[-1]})")
        ids.append(normal)
    return sorted(set(ids))


def check_mode(mode: str) -> None:
    if mode not in ("link", "copy"):
        raise InputError(f"unknown import mode {mode!r} (choose link or copy)")


def place_file(source: Path, dest: Path, mode: str) -> None:
    """`dest` becomes a symlink to `source` (absolute) or a copy of it (file or folder)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    if mode == "link":
        os.symlink(Path(source).resolve(), dest)
    elif Path(source).is_dir():
        shutil.copytree(source, dest)
    else:
        shutil.copy2(source, dest)


# -------------------------------------------------------------------------------------- KITTI

def _kitti_place(name: str) -> MemberPlace | None:
    """Member of an official KITTI odometry zip -> its place in the KITTI layout, or None."""
    parts = PurePosixPath(name.replace("\\", "/")).parts
    parts = parts[1:] if parts[:1] == ("dataset",) else parts
    if name.endswith("/"):
        return None
    if len(parts) >= 3 and parts[0] == "sequences":
        return parts[1], "/".join(parts[:3]), "/".join(parts)
    if len(parts) == 2 and parts[0] == "poses" and parts[1].endswith(".txt"):
        return parts[1][:-4], "/".join(parts), "/".join(parts)
    return None


def download_kitti(target: Path, parts: Sequence[str] = ("poses", "calib", "gray"),
                   sequences: Iterable[str | int] | None = None, progress: bool = True,
                   base_url: str = KITTI_BASE_URL, keep_archives: bool = False, retries: int = 3) -> list[str]:
    """Download KITTI odometry archives and unpack them into the KITTI layout under `target`.

    parts: any of "gray", "color", "calib", "poses" (see the module table). sequences: ids to
    unpack (default all); KITTI serves whole archives, so the full archive is always downloaded.
    Resumable (``fetch``), verified against the server's size and the sha256 recorded in
    ``<target>/download_manifest.json`` on first download, extracted safely (``extract_archive``),
    deleted after unpacking unless `keep_archives`. Every unpacked sequence with images is then
    validated with `kitti.open_sequence`. Returns the sequence ids with images under `target`.
    """
    target = Path(target)
    unknown = [p for p in parts if p not in KITTI_ARCHIVES]
    if unknown:
        raise InputError(f"unknown KITTI part(s) {unknown} (choose from {', '.join(KITTI_ARCHIVES)})")
    ids = sequence_ids(sequences, kitti.ALL_SEQUENCES, "KITTI sequence")
    wanted = None if ids is None else set(ids)
    for part in (p for p in KITTI_ARCHIVES if p in parts):
        install_archive(target, base_url + KITTI_ARCHIVES[part][0], _kitti_place, wanted,
                        progress=progress, retries=retries, keep_archives=keep_archives)
    with_images = [s for s in kitti.available_sequences(target) if (wanted is None or s in wanted)
                   and any((target / "sequences" / s / camera).is_dir() for camera in kitti.CAMERAS)]
    for name in with_images:
        for camera in (c for c in kitti.CAMERAS if (target / "sequences" / name / c).is_dir()):
            check_images(kitti.open_sequence(target, name, camera).image_paths)
    return with_images


def _kitti_root(source: Path) -> Path:
    for root in (source, source / "dataset"):
        if (root / "sequences").is_dir():
            return root
    raise InputError(f"{source}: not a KITTI odometry folder (expected sequences/NN/image_*/ and poses/NN.txt, "
                     "or dataset/sequences/... as the official zips unpack)")


def _first_lines(path: Path, count: int) -> str:
    """The first `count` non-empty lines of a text file (times.txt, a pose file), newline-terminated."""
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    return "".join(line + "\n" for line in lines[:count])


def _place_first_frames(seq: RawSequence, source: Path, tmp: Path, frames: int, mode: str) -> list[str]:
    """Stage the first `frames` frames of `seq`: the camera's images (linked or copied), times.txt and
    the pose file cut to that many lines, calib.txt linked or copied. Returns the staged units."""
    folder, camera = source / "sequences" / seq.name, seq.extra["camera"]
    unit = f"sequences/{seq.name}"
    for path in seq.image_paths[:frames]:
        place_file(path, tmp / unit / camera / path.name, mode)
    (tmp / unit / "times.txt").write_text(_first_lines(folder / "times.txt", frames))
    place_file(folder / "calib.txt", tmp / unit / "calib.txt", mode)
    units = [unit]
    if seq.poses is not None:
        pose_unit = f"poses/{seq.name}.txt"
        (tmp / pose_unit).parent.mkdir(parents=True, exist_ok=True)
        (tmp / pose_unit).write_text(_first_lines(source / pose_unit, frames))
        units.append(pose_unit)
    kitti.open_sequence(tmp, seq.name, camera)  # the cut sequence is a valid one
    return units


def import_kitti(source: Path, target: Path, sequences: Iterable[str | int] | None = None, camera: str = "auto",
                 mode: str = "link", frames: int | None = None) -> list[str]:
    """Validate a local KITTI odometry copy and link or copy it into the KITTI layout under `target`.

    source: a folder with ``sequences/`` (and ``poses/``), or the folder holding ``dataset/``.
    Every chosen sequence (default: all) is validated before anything is written: layout,
    consecutive frames, times and pose counts, the camera's calib row (`kitti.open_sequence`) and
    every image's end marker (`check_images`). mode "link": ``<target>/sequences/NN`` is a symlink
    to the source sequence folder and ``<target>/poses/NN.txt`` to its pose file (the source is
    never written to); "copy": the chosen camera folder, times.txt, calib.txt and the pose file are
    copied. Entries are built in a staging folder and renamed into place. Returns the ids imported.

    frames: take only the first `frames` frames of each sequence (a small real-frames dataset such
    as kitti-mini from a full KITTI copy): the chosen camera's first images, linked one by one or
    copied, times.txt and ``poses/NN.txt`` written with their first `frames` lines, calib.txt linked
    or copied. A sequence shorter than `frames` is an InputError, raised before anything is written.
    """
    check_mode(mode)
    if frames is not None and frames < 2:
        raise InputError(f"frames={frames}: a sequence needs at least 2 frames (one pair)")
    source, target = _kitti_root(Path(source)), Path(target)
    if target.resolve() == source.resolve():
        raise InputError(f"{target}: import target is the source folder itself")
    ids = sequence_ids(sequences, kitti.ALL_SEQUENCES, "KITTI sequence")
    ids = kitti.available_sequences(source) if ids is None else ids
    if not ids:
        raise InputError(f"{source / 'sequences'}: no sequence folders")
    opened = [kitti.open_sequence(source, name, camera) for name in ids]
    for seq in opened:
        if frames is not None and len(seq) < frames:
            raise InputError(f"{seq.source}: {len(seq)} frames, fewer than the {frames} asked for")
        check_images(seq.image_paths[:frames])
    with staging(target) as tmp:
        units = []
        for seq in opened:
            folder = source / "sequences" / seq.name
            unit = f"sequences/{seq.name}"
            if frames is not None:
                units += _place_first_frames(seq, source, tmp, frames, mode)
                continue
            if mode == "link":
                place_file(folder, tmp / unit, mode)
            else:
                for item in (seq.extra["camera"], "times.txt", "calib.txt"):
                    place_file(folder / item, tmp / unit / item, mode)
            units.append(unit)
            if seq.poses is not None:
                place_file(source / "poses" / f"{seq.name}.txt", tmp / "poses" / f"{seq.name}.txt", mode)
                units.append(f"poses/{seq.name}.txt")
        install(tmp, target, units)
    return ids
