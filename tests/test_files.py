"""Tests of isojax._files: the output check (what may be written and what never is), the atomic writer, symbolic
links, temporary files on every failure and interruption, and the JSON encoder. Files live in ``tmp_path``."""

from __future__ import annotations

import json
import os
import stat
import threading

import pytest

from isojax import _files
from isojax._files import atomic_write, check_output, json_text, protect, remove_temporaries
from isojax.errors import IsojaxError, OutputError


def temporaries(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(_files.TMP_PREFIX))


def refused(path, *fragments) -> str:
    """``check_output(path)`` raises a one-line OutputError ``"{path}: {problem}; {fix}"`` with every fragment."""
    with pytest.raises(OutputError) as info:
        check_output(path)
    msg = str(info.value)
    assert "\n" not in msg and "; " in msg, msg
    assert msg.startswith(f"{os.fspath(path) or repr('')}: "), msg
    for f in fragments:
        assert f in msg, msg
    assert isinstance(info.value, IsojaxError)
    return msg


# ---------------------------------------------------------------------------------------------------------------------
# What is refused


def test_a_new_file_and_an_existing_regular_file_are_accepted(tmp_path):
    assert check_output(tmp_path / "new.json") == tmp_path / "new.json"
    (tmp_path / "old.json").write_text("old")
    assert check_output(tmp_path / "old.json") == tmp_path / "old.json"
    assert temporaries(tmp_path) == []  # the probe of the folder leaves nothing


def test_missing_folder_directory_and_bad_names(tmp_path):
    refused(tmp_path / "no" / "out.json", "does not exist", "create it")
    refused(tmp_path, "is a directory", "result.json")
    refused("", "not a file name")
    refused(f"{tmp_path}/sub/", "not a file name", "result.json")
    refused(tmp_path / ("x" * 256), "File name too long")
    (tmp_path / "file").write_text("")
    refused(tmp_path / "file" / "out.json", "Not a directory")


def test_a_folder_that_takes_no_new_file_is_refused(tmp_path, monkeypatch):
    # (Simulated: as root every folder takes a file.)
    def refuse(folder):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(_files, "_create_temporary", refuse)
    refused(tmp_path / "out.json", f"cannot write in {tmp_path} (Permission denied)")


def test_special_files_are_refused(tmp_path, char_device):
    refused(char_device, "a character device", "only regular files")
    os.mkfifo(tmp_path / "fifo")
    refused(tmp_path / "fifo", "a named pipe")


def test_a_read_only_file_is_not_replaced(tmp_path):
    path = tmp_path / "kept.json"
    path.write_text("precious")
    path.chmod(0o444)
    refused(path, "read-only")
    with pytest.raises(OutputError):
        atomic_write(path, "new")
    assert path.read_text() == "precious"


def test_inputs_are_never_outputs_by_any_path(tmp_path, monkeypatch):
    mesh = tmp_path / "a.off"
    mesh.write_text("mesh")
    os.link(mesh, tmp_path / "hard.off")
    os.symlink(mesh, tmp_path / "soft.json")
    folder = tmp_path / "dataset"
    (folder / "report").mkdir(parents=True)
    (folder / "b.off").write_text("b")
    (folder / "corres").mkdir()
    (folder / "corres" / "b.vts").write_text("1")
    (folder / "report" / "summary.md").write_text("old report")
    monkeypatch.chdir(tmp_path)
    with protect({"the source mesh": "a.off", "the dataset folder": folder, "a missing input": "nowhere.off"}):
        refused("a.off", "is the source mesh of this run (a.off)", "never writes onto its inputs")
        refused(f"./../{tmp_path.name}/a.off", "the source mesh")
        refused("hard.off", "the source mesh")  # a hard link is the same file
        refused("soft.json", "a symbolic link to", "the source mesh")
        refused(folder / "b.off", "a file in the dataset folder")
        refused(folder / "corres" / "b.vts", "a file in the dataset folder")
        atomic_write(folder / "report" / "summary.md", "new report")  # what isojax writes, not reads
        with pytest.raises(OutputError, match="the source mesh"):
            atomic_write("a.off", "{}")
        assert check_output(folder / "new.json")  # a new file beside the inputs is fine
        assert check_output("nowhere.off")
    assert mesh.read_text() == "mesh" and (folder / "b.off").read_text() == "b"
    assert check_output("a.off")  # outside the block nothing is protected


# ---------------------------------------------------------------------------------------------------------------------
# Symbolic links are written through


def test_a_symbolic_link_is_written_through(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    atomic_write(link, "new")
    assert link.is_symlink() and os.readlink(link) == str(target)  # the link is kept
    assert target.read_text() == "new"


def test_a_dangling_link_creates_its_target_and_links_to_special_files_are_refused(tmp_path, char_device):
    link = tmp_path / "dangling.json"
    link.symlink_to(tmp_path / "later.json")
    atomic_write(link, "made")
    assert (tmp_path / "later.json").read_text() == "made" and link.is_symlink()
    (tmp_path / "null.json").symlink_to(char_device)
    refused(tmp_path / "null.json", f"a symbolic link to {char_device}", "a character device")
    (tmp_path / "away.json").symlink_to(tmp_path / "no" / "such.json")
    refused(tmp_path / "away.json", "does not exist")
    (tmp_path / "loop1").symlink_to(tmp_path / "loop2")
    (tmp_path / "loop2").symlink_to(tmp_path / "loop1")
    refused(tmp_path / "loop1", "cannot be used as an output file")


# ---------------------------------------------------------------------------------------------------------------------
# The atomic writer


def test_long_legal_names_are_written(tmp_path):
    path = tmp_path / ("r" * 250 + ".json")  # 255 characters: the longest legal name
    atomic_write(path, "{}")
    assert path.read_text() == "{}" and temporaries(tmp_path) == []


def test_permissions_new_files_follow_the_umask_replaced_files_keep_theirs(tmp_path):
    new = tmp_path / "new.json"
    atomic_write(new, "x")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(new.stat().st_mode) == 0o666 & ~umask
    old = tmp_path / "old.json"
    old.write_text("x")
    old.chmod(0o640)
    atomic_write(old, b"y")
    assert stat.S_IMODE(old.stat().st_mode) == 0o640 and old.read_bytes() == b"y"


@pytest.mark.parametrize("fault", [OSError("disk full"), KeyboardInterrupt()])
def test_a_failed_or_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path, fault):
    path = tmp_path / "out.json"
    path.write_text("previous")

    def writer(tmp):
        open(tmp, "w").write("half")
        raise fault

    before = _files.commit_count()
    with pytest.raises(type(fault)):
        atomic_write(path, writer=writer)
    assert path.read_text() == "previous" and temporaries(tmp_path) == []
    assert _files.commit_count() == before
    atomic_write(path, "done")
    assert _files.commit_count() == before + 1


def test_remove_temporaries_deletes_what_an_interrupted_write_left(tmp_path):
    # A signal can arrive between creating the temporary file and entering the writer's own cleanup: the registry
    # still knows the file, and the CLI removes it.
    name, fd = _files._create_temporary(tmp_path)
    os.close(fd)
    assert temporaries(tmp_path) == [os.path.basename(name)]
    remove_temporaries()
    assert temporaries(tmp_path) == []
    remove_temporaries()  # idempotent


def test_concurrent_writers_use_distinct_temporaries(tmp_path):
    errors = []

    def write(i):
        try:
            atomic_write(tmp_path / f"f{i}.json", str(i) * 1000)
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=write, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and temporaries(tmp_path) == []
    assert all((tmp_path / f"f{i}.json").read_text() == str(i) * 1000 for i in range(8))


def test_json_text_is_strict_json_one_key_per_line():
    import numpy as np

    text = json_text({"a": np.float32(1.5), "b": [float("nan"), np.int64(2)], "c": (1, 2)})
    assert json.loads(text) == {"a": 1.5, "b": [None, 2], "c": [1, 2]}
    assert text.count("\n") == 5
