"""Issue 20 item 5: every archive goes through `guides_pl.zoo.archive.safe_extract`: members are
checked first and every refused one is named, extraction goes to a temp folder and is renamed into
place, and a refused or broken archive leaves nothing behind (nor changes an earlier extraction)."""

from __future__ import annotations

import io
import re
import tarfile
import zipfile
from pathlib import Path

import pytest

from guides_pl.zoo.archive import ArchiveError, UnsafeArchiveError, safe_extract

ROOT = Path(__file__).resolve().parents[1]
META = "guides_pl_instructor.json"


def _tar(path: Path, members: dict[str, bytes], symlink: str | None = None) -> Path:
    with tarfile.open(path, "w:gz") as tf:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
        if symlink:
            info = tarfile.TarInfo(symlink)
            info.type, info.linkname = tarfile.SYMTYPE, "/etc/passwd"
            tf.addfile(info)
    return path


def _zip(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(zipfile.ZipInfo(name), data)
    return path


def _left(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_every_refused_member_is_named_and_nothing_is_written(tmp_path: Path) -> None:
    archive = _tar(tmp_path / "b.tar.gz", {"ok.txt": b"1", "../up.txt": b"2", "/abs.txt": b"3"}, symlink="link")
    with pytest.raises(UnsafeArchiveError) as info:
        safe_extract(archive, tmp_path / "out")
    msg = str(info.value)
    assert str(archive) in msg and all(n in msg for n in ("'../up.txt'", "'/abs.txt'", "'link'"))
    assert _left(tmp_path) == ["b.tar.gz"]


@pytest.mark.parametrize("name", ["/etc/evil.txt", "C:/evil.txt", "\\\\server\\evil.txt", "a/../../evil.txt"])
def test_zip_members_with_absolute_or_escaping_paths_are_refused(tmp_path: Path, name: str) -> None:
    archive = _zip(tmp_path / "b.zip", {"ok.txt": b"1", name: b"2"})
    with pytest.raises(UnsafeArchiveError, match=re.escape(repr(name))):
        safe_extract(archive, tmp_path / "out")
    assert _left(tmp_path) == ["b.zip"]


def test_a_broken_archive_keeps_the_earlier_extraction(tmp_path: Path) -> None:
    good = _tar(tmp_path / "good.tar.gz", {"a/x.txt": b"x"})
    assert [p.read_bytes() for p in safe_extract(good, tmp_path / "out")] == [b"x"]
    data = good.read_bytes()
    (tmp_path / "cut.tar.gz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ArchiveError, match="cut.tar.gz"):
        safe_extract(tmp_path / "cut.tar.gz", tmp_path / "out")
    assert (tmp_path / "out" / "a" / "x.txt").read_bytes() == b"x"
    assert _left(tmp_path) == ["cut.tar.gz", "good.tar.gz", "out"]


@pytest.mark.parametrize("kind", ["tar_dotdot", "zip_absolute", "no_instructor"])
def test_the_instructor_loader_refuses_and_leaves_nothing_behind(tmp_path: Path, kind: str) -> None:
    from guides_pl.instructor.inference import Instructor

    cache = tmp_path / "cache"
    cache.mkdir()
    if kind == "tar_dotdot":
        archive = _tar(cache / "instr.tar.gz", {META: b"{}", "../escape.txt": b"x"})
    elif kind == "zip_absolute":
        archive = _zip(cache / "instr.zip", {META: b"{}", "/tmp/guides_pl_zip_escape.txt": b"x"})
    else:
        archive = _tar(cache / "instr.tar.gz", {"readme.txt": b"x"})
    with pytest.raises(ArchiveError, match=re.escape(str(archive))):
        Instructor.from_pretrained(archive)
    assert _left(cache) == [archive.name] and _left(tmp_path) == ["cache"]


def test_no_other_module_extracts_archives() -> None:
    users = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "guides_pl").rglob("*.py")
                   if re.search(r"\.extractall\(|\.extract\(|unpack_archive\(", p.read_text()))
    assert users == ["guides_pl/zoo/archive.py"]
