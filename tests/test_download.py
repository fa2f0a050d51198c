"""Download machinery against a local HTTP server: resume, checksums, safe extraction, KITTI and Malaga."""

from __future__ import annotations

import hashlib
import http.server
import io
import json
import re
import tarfile
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_datasets import kitti_files, malaga_files, pose_text, write_files

from pipeline.datasets import download, kitti, malaga
from pipeline.errors import InputError


class _Handler(http.server.BaseHTTPRequestHandler):
    """GET with `Range: bytes=N-` (206), optionally ignoring Range or cutting one transfer midway."""

    def do_GET(self) -> None:
        srv = self.server
        srv.requests.append((self.path, self.headers.get("Range")))
        data = srv.files.get(self.path)
        if data is None:
            self.send_error(404)
            return
        start = 0
        match = re.fullmatch(r"bytes=(\d+)-", self.headers.get("Range") or "")
        if match and not srv.ignore_range:
            start = int(match[1])
            if start >= len(data):
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{len(data)}")
                self.end_headers()
                return
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
        else:
            self.send_response(200)
        body = data[start:]
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        cut, srv.cut_after = srv.cut_after, None
        self.wfile.write(body if cut is None else body[:cut])  # then the connection closes

    def log_message(self, *args) -> None:
        pass


@pytest.fixture
def server():
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    httpd.files, httpd.requests, httpd.cut_after, httpd.ignore_range = {}, [], None, False
    httpd.url = f"http://127.0.0.1:{httpd.server_address[1]}/"
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    thread.start()
    yield httpd
    httpd.shutdown()
    httpd.server_close()


def zip_bytes(files: dict[str, bytes], prefix: str = "") -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf:
        for name, data in files.items():
            zf.writestr(prefix + name, data)
    return buffer.getvalue()


def zip_with_symlink(name: str, target: str) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf:
        zf.writestr("dataset/sequences/00/times.txt", b"0\n")
        info = zipfile.ZipInfo(name)
        info.external_attr = (0o120777 << 16)
        zf.writestr(info, target)
    return buffer.getvalue()


def tar_bytes(files: dict[str, bytes], links: dict[str, str] | None = None) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tf:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
        for name, target in (links or {}).items():
            info = tarfile.TarInfo(name)
            info.type, info.linkname = tarfile.SYMTYPE, target
            tf.addfile(info)
    return buffer.getvalue()


def kitti_archives() -> dict[str, bytes]:
    """Tiny stand-ins for the official KITTI zips (two sequences, members under dataset/)."""
    files = kitti_files("00", 3) | kitti_files("01", 2)
    images = {k: v for k, v in files.items() if k.startswith("sequences")}
    calib = {k: v + b"Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n" if k.endswith("calib.txt") else v
             for k, v in images.items() if k.endswith(".txt")}
    poses = {k: v for k, v in files.items() if k.startswith("poses")}
    return {"/data_odometry_gray.zip": zip_bytes(images, "dataset/"),
            "/data_odometry_calib.zip": zip_bytes(calib, "dataset/"),
            "/data_odometry_poses.zip": zip_bytes(poses, "dataset/")}


PAYLOAD = np.random.default_rng(0).integers(0, 256, 300_000, dtype=np.uint8).tobytes()


# ------------------------------------------------------------------------------------ fetch

def test_fetch_resumes_after_interrupted_transfer(server, tmp_path: Path) -> None:
    server.files["/big.bin"] = PAYLOAD
    server.cut_after = 100_000
    digest = download.fetch(server.url + "big.bin", tmp_path / "big.bin", progress=False, retries=1)
    assert (tmp_path / "big.bin").read_bytes() == PAYLOAD
    assert digest == hashlib.sha256(PAYLOAD).hexdigest()
    assert server.requests == [("/big.bin", None), ("/big.bin", "bytes=100000-")]
    assert not (tmp_path / "big.bin.part").exists()


def test_fetch_keeps_growing_part_file_across_calls(server, tmp_path: Path) -> None:
    server.files["/big.bin"] = PAYLOAD
    server.cut_after = 120_000
    with pytest.raises(InputError, match=r"big.bin.part: download of .* interrupted .*got 120000 of 300000 bytes"):
        download.fetch(server.url + "big.bin", tmp_path / "big.bin", progress=False, retries=0)
    assert (tmp_path / "big.bin.part").stat().st_size == 120_000 and not (tmp_path / "big.bin").exists()
    download.fetch(server.url + "big.bin", tmp_path / "big.bin", progress=False, retries=0)
    assert (tmp_path / "big.bin").read_bytes() == PAYLOAD
    assert server.requests[-1] == ("/big.bin", "bytes=120000-")


def test_fetch_restarts_cleanly_when_server_ignores_range(server, tmp_path: Path) -> None:
    server.files["/big.bin"] = PAYLOAD
    server.ignore_range = True
    (tmp_path / "big.bin.part").write_bytes(b"stale bytes from another file")
    download.fetch(server.url + "big.bin", tmp_path / "big.bin", progress=False)
    assert (tmp_path / "big.bin").read_bytes() == PAYLOAD
    assert server.requests == [("/big.bin", "bytes=29-")]


def test_fetch_completes_a_part_file_that_already_holds_everything(server, tmp_path: Path) -> None:
    server.files["/big.bin"] = PAYLOAD
    (tmp_path / "big.bin.part").write_bytes(PAYLOAD)
    download.fetch(server.url + "big.bin", tmp_path / "big.bin", progress=False)
    assert (tmp_path / "big.bin").read_bytes() == PAYLOAD
    assert server.requests == [("/big.bin", "bytes=300000-")]  # answered 416, nothing sent


def test_fetch_checksum_mismatch_deletes_the_file(server, tmp_path: Path) -> None:
    server.files["/big.bin"] = PAYLOAD
    expected = "0" * 64
    with pytest.raises(InputError) as info:
        download.fetch(server.url + "big.bin", tmp_path / "big.bin", sha256=expected, progress=False)
    message = str(info.value)
    assert f"{tmp_path / 'big.bin'}: sha256 mismatch" in message
    assert expected in message and hashlib.sha256(PAYLOAD).hexdigest() in message
    assert list(tmp_path.iterdir()) == []  # nothing half-written stays


def test_fetch_missing_file_is_a_clear_error(server, tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"nothing.zip: HTTP 404"):
        download.fetch(server.url + "nothing.zip", tmp_path / "nothing.zip", progress=False)


def test_progress_is_quiet_in_ci_and_without_tty(monkeypatch) -> None:
    monkeypatch.setenv("CI", "true")
    assert download.progress_enabled(True) is False
    monkeypatch.delenv("CI")
    monkeypatch.setattr("sys.stderr.isatty", lambda: False, raising=False)
    assert download.progress_enabled(True) is False and download.progress_enabled(False) is False


# ---------------------------------------------------------------------------------- extract

@pytest.mark.parametrize("member", ["../evil.txt", "/tmp/evil.txt", "dataset/../../evil.txt", "C:/evil.txt"])
def test_zip_slip_member_is_refused(tmp_path: Path, member: str) -> None:
    archive = tmp_path / "bad.zip"
    archive.write_bytes(zip_bytes({"dataset/sequences/00/times.txt": b"0\n", member: b"owned"}))
    dest = tmp_path / "out" / "inner"
    dest.mkdir(parents=True)
    with pytest.raises(InputError, match=re.escape(f"{archive}: refusing member {member!r}")):
        download.extract_archive(archive, dest, lambda name: name)
    assert list(dest.iterdir()) == [] and not list(tmp_path.rglob("evil.txt"))


def test_zip_symlink_pointing_outside_is_refused(tmp_path: Path) -> None:
    archive = tmp_path / "link.zip"
    archive.write_bytes(zip_with_symlink("dataset/sequences/00/calib.txt", "../../../../etc/passwd"))
    with pytest.raises(InputError, match="refusing link 'dataset/sequences/00/calib.txt' -> '../../../../etc/passwd'"):
        download.extract_archive(archive, tmp_path / "out", lambda name: name)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("files", "links", "message"),
    [
        ({"malaga-urban-dataset-extract-07/ok.txt": b"1", "malaga-urban-dataset-extract-07/../../evil.txt": b"2"}, None,
         "refusing member 'malaga-urban-dataset-extract-07/../../evil.txt'"),
        ({"x/ok.txt": b"1"}, {"x/passwd": "/etc/passwd"}, "refusing link 'x/passwd' -> '/etc/passwd'"),
        ({"x/ok.txt": b"1"}, {"x/up": "../../outside"}, "refusing link 'x/up' -> '../../outside'"),
    ],
)
def test_tar_slip_is_refused(tmp_path: Path, files: dict, links: dict | None, message: str) -> None:
    archive = tmp_path / "bad.tar.gz"
    archive.write_bytes(tar_bytes(files, links))
    dest = tmp_path / "out"
    dest.mkdir()
    with pytest.raises(InputError, match=re.escape(message)):
        download.extract_archive(archive, dest, lambda name: name)
    assert list(dest.iterdir()) == [] and not list(tmp_path.rglob("evil.txt"))


def test_tar_extracts_with_inside_link(tmp_path: Path) -> None:
    archive = tmp_path / "good.tar.gz"
    archive.write_bytes(tar_bytes({"x/a.txt": b"abc"}, {"x/b.txt": "a.txt"}))
    download.extract_archive(archive, tmp_path / "out", lambda name: "y/" + name)
    assert (tmp_path / "out/y/x/b.txt").read_bytes() == b"abc"


# ------------------------------------------------------------------------------------ KITTI

def test_download_kitti_gives_a_layout_open_sequence_reads(server, tmp_path: Path) -> None:
    server.files |= kitti_archives()
    target = tmp_path / "raw" / "kitti"
    ids = download.download_kitti(target, sequences=["00"], progress=False, base_url=server.url)
    assert ids == ["00"] and kitti.available_sequences(target) == ["00"]
    seq = kitti.open_sequence(target, "00")
    assert len(seq) == 3 and seq.extra["camera"] == "image_0"
    np.testing.assert_array_equal(seq.times, [0.0, 0.1, 0.2])
    np.testing.assert_allclose(seq.poses[:, 2, 3], [0.0, 1.0, 2.0])
    assert "Tr" in kitti.read_calib(target / "sequences/00/calib.txt")  # the calib archive's copy won
    manifest = json.loads((target / download.MANIFEST).read_text())
    for name in ("data_odometry_gray.zip", "data_odometry_calib.zip", "data_odometry_poses.zip"):
        data = server.files["/" + name]
        assert manifest[name]["sha256"] == hashlib.sha256(data).hexdigest() and manifest[name]["bytes"] == len(data)
        assert manifest[name]["contains"] == ["00", "01"] and manifest[name]["extracted"] == ["00"]
    assert not any((target / "archives").iterdir())  # archives deleted after unpacking
    count = len(server.requests)
    assert download.download_kitti(target, sequences=["00"], progress=False, base_url=server.url) == ["00"]
    assert len(server.requests) == count  # already installed: nothing downloaded again


def test_download_kitti_recorded_checksum_mismatch_installs_nothing(server, tmp_path: Path) -> None:
    server.files |= kitti_archives()
    target = tmp_path / "kitti"
    download.download_kitti(target, parts=["gray"], sequences=["00"], progress=False, base_url=server.url)
    recorded = hashlib.sha256(server.files["/data_odometry_gray.zip"]).hexdigest()
    server.files["/data_odometry_gray.zip"] = zip_bytes(kitti_files("01", 4), "dataset/")  # the server's file changed
    with pytest.raises(InputError) as info:
        download.download_kitti(target, parts=["gray"], sequences=["01"], progress=False, base_url=server.url)
    message = str(info.value)
    assert "data_odometry_gray.zip: sha256 mismatch" in message and recorded in message
    assert hashlib.sha256(server.files["/data_odometry_gray.zip"]).hexdigest() in message
    assert kitti.available_sequences(target) == ["00"] and list((target / "archives").iterdir()) == []
    assert len(kitti.open_sequence(target, "00")) == 3


def test_download_kitti_refuses_zip_slip_archive(server, tmp_path: Path) -> None:
    files = {f"dataset/{k}": v for k, v in kitti_files("00", 3).items()} | {"dataset/../../evil.txt": b"owned"}
    server.files["/data_odometry_gray.zip"] = zip_bytes(files)
    target = tmp_path / "kitti"
    with pytest.raises(InputError, match=r"data_odometry_gray.zip: refusing member 'dataset/../../evil.txt'"):
        download.download_kitti(target, parts=["gray"], progress=False, base_url=server.url)
    assert not (target / "sequences").exists() and not list(tmp_path.rglob("evil.txt"))
    assert download.read_manifest(target) == {} and list((target / "archives").iterdir()) == []
    assert [p.name for p in target.iterdir()] == ["archives", download.MANIFEST]


def test_download_kitti_rejects_unknown_parts_and_ids(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"unknown KITTI part\(s\) \['grey'\]"):
        download.download_kitti(tmp_path, parts=["grey"])
    with pytest.raises(InputError, match="unknown KITTI sequence id '30'"):
        download.download_kitti(tmp_path, sequences=["30"])


@pytest.mark.parametrize("mode", ["link", "copy"])
def test_import_kitti_first_frames(tmp_path: Path, mode: str) -> None:
    source = write_files(tmp_path / "kitti", kitti_files("00", 7))
    target = tmp_path / "raw" / "kitti-mini"
    assert download.import_kitti(source, target, sequences=["0"], camera="image_0", mode=mode, frames=4) == ["00"]
    folder = target / "sequences" / "00"
    images = sorted((folder / "image_0").iterdir())
    assert [p.name for p in images] == [f"{i:06d}.png" for i in range(4)]
    assert all(p.is_symlink() == (mode == "link") for p in images)
    assert len((folder / "times.txt").read_text().splitlines()) == 4
    assert len((target / "poses" / "00.txt").read_text().splitlines()) == 4
    assert (folder / "calib.txt").read_bytes() == (source / "sequences/00/calib.txt").read_bytes()
    seq = kitti.open_sequence(target, "00", "image_0")
    assert len(seq) == 4 and len(seq.poses) == 4
    np.testing.assert_allclose(seq.poses[:, 2, 3], [0.0, 1.0, 2.0, 3.0])
    assert len(kitti.open_sequence(source, "00")) == 7 and not list(target.glob(".staging-*"))  # source untouched


def test_import_kitti_first_frames_replaces_a_linked_sequence(tmp_path: Path) -> None:
    source = write_files(tmp_path / "kitti", kitti_files("00", 5))
    target = tmp_path / "mini"
    download.import_kitti(source, target, mode="link")
    assert (target / "sequences" / "00").is_symlink()
    download.import_kitti(source, target, mode="link", frames=3)
    assert not (target / "sequences" / "00").is_symlink() and len(kitti.open_sequence(target, "00")) == 3
    assert len(kitti.open_sequence(source, "00")) == 5  # the unlinked source kept its frames


@pytest.mark.parametrize(("frames", "message"), [(9, "5 frames, fewer than the 9 asked for"),
                                                 (1, "at least 2 frames")])
def test_import_kitti_first_frames_refuses_bad_counts(tmp_path: Path, frames: int, message: str) -> None:
    source = write_files(tmp_path / "kitti", kitti_files("00", 5))
    target = tmp_path / "mini"
    with pytest.raises(InputError) as info:
        download.import_kitti(source, target, frames=frames)
    assert message in str(info.value) and "\n" not in str(info.value)
    assert not target.exists()  # refused before anything is written


def test_cli_download_kitti_first_frames(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from lsvo_cli import app

    source = write_files(tmp_path / "kitti", kitti_files("00", 6))
    target = tmp_path / "kitti-mini"
    args = ["download", "kitti", "--source", str(source), "--sequences", "00", "--camera", "image_0",
            "--target", str(target)]
    result = CliRunner().invoke(app, [*args, "--frames", "4"])
    assert result.exit_code == 0, result.output
    assert len(kitti.open_sequence(target, "00", "image_0")) == 4
    result = CliRunner().invoke(app, [*args, "--frames", "7"])
    assert result.exit_code == 1 and result.output.strip().splitlines() == [
        f"error: {source / 'sequences/00/image_0'}: 6 frames, fewer than the 7 asked for"]
    result = CliRunner().invoke(app, ["download", "kitti", "--frames", "4", "--target", str(target),
                                      "--download-to", str(target)])
    assert result.exit_code == 1 and "need a target of their own" in result.output


# ----------------------------------------------------------------------------------- Malaga

def test_download_malaga_with_poses(server, tmp_path: Path) -> None:
    server.files["/malaga-urban-dataset-extract-07.zip"] = zip_bytes(malaga_files("07", 4))
    poses = write_files(tmp_path / "orbslam2", {"07.txt": pose_text(4, 0.5).encode()})
    target = tmp_path / "raw" / "malaga"
    assert malaga.download_malaga(target, ["7"], poses, progress=False, base_url=server.url) == ["07"]
    assert not (target / malaga.extract_folder("07")).is_symlink()
    seq = malaga.open_malaga_sequence(target, "07")
    assert len(seq) == 4 and seq.extra["calibration"] == "file" and seq.camera[0, 0] == 800.0
    np.testing.assert_allclose(seq.poses[:, 2, 3], [0.0, 0.5, 1.0, 1.5])


def test_install_archive_unpacks_malaga_tar_without_top_folder(server, tmp_path: Path) -> None:
    folder = malaga.extract_folder("02")
    files = {k.removeprefix(folder + "/"): v for k, v in malaga_files("02", 3).items()}
    server.files["/extract-02.tar.gz"] = tar_bytes(files)
    target = tmp_path / "malaga"
    keys = download.install_archive(target, server.url + "extract-02.tar.gz", malaga._malaga_place("02"), {"02"},
                                    progress=False)
    assert keys == ["02"] and len(malaga.open_malaga_sequence(target, "02")) == 3
