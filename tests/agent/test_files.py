"""agent.files: the temporary-file helpers the scripts write their outputs through."""

import os
import stat
import threading

import pytest

from agent.files import replace_text, temp_beside


def test_temp_beside_is_a_new_file_in_the_same_folder_with_plain_permissions(tmp_path):
    target = tmp_path / "row.json"
    plain = tmp_path / "plain"
    plain.write_text("")
    a, b = temp_beside(target, ".part"), temp_beside(target, ".part")
    assert a != b and a.parent == b.parent == tmp_path
    assert a.name.startswith("row.") and a.name.endswith(".part")
    assert a.stat().st_size == 0
    assert stat.S_IMODE(a.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)


def test_replace_text_writes_the_text_and_leaves_no_temporary_file(tmp_path):
    target = tmp_path / "row.json"
    replace_text(target, "old\n")
    replace_text(target, "new\n")
    assert target.read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["row.json"]


def test_replace_text_that_fails_keeps_the_old_file_and_removes_its_temporary(tmp_path):
    target = tmp_path / "row.json"
    target.write_text("old\n")
    with pytest.raises(TypeError):
        replace_text(target, b"not text")  # bytes: write_text refuses them
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["row.json"]


def test_replace_text_from_several_writers_at_once_leaves_one_whole_text(tmp_path):
    target = tmp_path / "row.json"
    texts = [str(i) * 200_000 for i in range(6)]
    threads = [threading.Thread(target=lambda t=t: [replace_text(target, t) for _ in range(5)]) for t in texts]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert target.read_text() in texts
    assert os.listdir(tmp_path) == ["row.json"]
