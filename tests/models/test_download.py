"""`mshuman models download` against archives served on 127.0.0.1 (tests have no internet)."""

import http.server
import io
import socketserver
import tarfile
import threading
import zipfile
from pathlib import Path

import pytest

from mshuman.errors import MshumanError
from mshuman.models.download import download_ms_human_700, safe_extract

TINY_MODEL = "<mujoco model='MS-Human-700-test'><worldbody><body><joint type='hinge'/><geom size='0.1'/></body></worldbody></mujoco>"


@pytest.fixture
def server(tmp_path):
    root = tmp_path / "www"
    root.mkdir()

    class Handler(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *a, **k):
            super().__init__(*a, directory=str(root), **k)

        def log_message(self, *a):
            pass

    httpd = socketserver.TCPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield root, f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


def _tar(path: Path, members: dict[str, bytes], links: dict[str, str] | None = None) -> Path:
    with tarfile.open(path, "w:gz") as t:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            t.addfile(info, io.BytesIO(data))
        for name, target in (links or {}).items():
            info = tarfile.TarInfo(name)
            info.type = tarfile.SYMTYPE
            info.linkname = target
            t.addfile(info)
    return path


def test_download_installs_model_and_motion(server, tmp_path, monkeypatch):
    root, url = server
    monkeypatch.setenv("MSHUMAN_CACHE", str(tmp_path / "cache"))
    _tar(root / "release.tar.gz", {
        "MS-Human-700-main/README.md": b"readme",
        "MS-Human-700-main/MS-Human-700.xml": TINY_MODEL.encode(),
        "MS-Human-700-main/assets/geometry/bone.stl": b"solid",
    })
    (root / "walking_gait.npz").write_bytes(b"npz-bytes")
    out = download_ms_human_700(f"{url}/release.tar.gz", f"{url}/walking_gait.npz")
    model_dir = Path(out["model_dir"])
    assert model_dir == tmp_path / "cache" / "ms_human_700"
    assert (model_dir / "MS-Human-700.xml").read_text() == TINY_MODEL
    assert (model_dir / "assets" / "geometry" / "bone.stl").is_file()
    assert Path(out["motion_file"]).read_bytes() == b"npz-bytes"
    # the cache is now a place the registry finds the model
    from mshuman.models import resolve

    monkeypatch.delenv("MSHUMAN_HOME", raising=False)
    assert resolve("ms-human-700").origin == "cache"
    # no temporary files left behind
    assert not [p for p in (tmp_path / "cache").iterdir() if p.name.startswith(".")]


def test_download_zip_archive(server, tmp_path):
    root, url = server
    with zipfile.ZipFile(root / "release.zip", "w") as z:
        z.writestr("x/MS-Human-700.xml", TINY_MODEL)
    out = download_ms_human_700(f"{url}/release.zip", dest=tmp_path / "dest", with_motion=False)
    assert (Path(out["model_dir"]) / "MS-Human-700.xml").is_file()


def test_archive_without_model_is_refused(server, tmp_path):
    root, url = server
    _tar(root / "wrong.tar.gz", {"repo/README.md": b"x"})
    with pytest.raises(MshumanError, match="does not contain MS-Human-700.xml"):
        download_ms_human_700(f"{url}/wrong.tar.gz", dest=tmp_path / "dest", with_motion=False)
    assert not (tmp_path / "dest").exists()


def test_unreachable_url_is_a_clear_error(tmp_path):
    with pytest.raises(MshumanError, match="download of .* failed"):
        download_ms_human_700("http://127.0.0.1:9/none.tar.gz", dest=tmp_path / "d", with_motion=False)


@pytest.mark.parametrize("members,links,message", [
    ({"/etc/MS-Human-700.xml": b"x"}, None, "absolute path"),
    ({"r/../../MS-Human-700.xml": b"x"}, None, r"'\.\.' component"),
    ({"r/MS-Human-700.xml": b"x"}, {"r/evil": "../../outside"}, "points outside"),
    ({"r/MS-Human-700.xml": b"x"}, {"r/abs": "/etc/passwd"}, "points outside"),
])
def test_unsafe_members_are_refused(tmp_path, members, links, message):
    archive = _tar(tmp_path / "a.tar.gz", members, links)
    dest = tmp_path / "dest"
    with pytest.raises(MshumanError, match=message):
        safe_extract(archive, dest)
    assert not dest.exists() and not (tmp_path.parent / "outside").exists()


def test_link_inside_destination_is_accepted(tmp_path):
    archive = _tar(tmp_path / "a.tar.gz", {"r/MS-Human-700.xml": b"x", "r/a/b.txt": b"y"}, {"r/a/link": "b.txt"})
    safe_extract(archive, tmp_path / "dest")
    assert (tmp_path / "dest" / "MS-Human-700.xml").is_file()


def test_existing_destination_is_never_replaced(tmp_path):
    dest = tmp_path / "dest"
    safe_extract(_tar(tmp_path / "1.tar.gz", {"r/MS-Human-700.xml": b"one", "r/old.txt": b"o"}), dest)
    with pytest.raises(MshumanError, match="already holds a copy of MS-Human-700"):
        safe_extract(_tar(tmp_path / "2.tar.gz", {"r/MS-Human-700.xml": b"two"}), dest)
    assert (dest / "MS-Human-700.xml").read_bytes() == b"one" and (dest / "old.txt").read_bytes() == b"o"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["1.tar.gz", "2.tar.gz", "dest"]  # no staging left


def test_user_files_and_file_destinations_are_refused_before_download(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    with pytest.raises(MshumanError, match="already holds files"):
        download_ms_human_700("http://127.0.0.1:9/never-fetched.tar.gz", dest=mine, with_motion=False)
    assert (mine / "notes.txt").read_text() == "keep"
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(MshumanError, match="is a file"):
        download_ms_human_700("http://127.0.0.1:9/never-fetched.tar.gz", dest=afile, with_motion=False)
    assert afile.read_text() == "x" and not (tmp_path / ".afile-old").exists()


def test_empty_destination_directory_is_used(tmp_path):
    dest = tmp_path / "dest"
    dest.mkdir()
    safe_extract(_tar(tmp_path / "1.tar.gz", {"r/MS-Human-700.xml": b"one"}), dest)
    assert (dest / "MS-Human-700.xml").read_bytes() == b"one"
