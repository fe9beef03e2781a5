"""mrest.outputs: output directories are checked, marked, and deleted only when marked."""

from __future__ import annotations

import json

import pytest

from mrest.outputs import (
    MARKER,
    OutputPathError,
    check_output_dir,
    check_output_file,
    claim_output_dir,
    mark_if_new,
    read_marker,
    remove_output_dir,
)


def _user_dir(tmp_path):
    d = tmp_path / "victim"
    (d / "sub").mkdir(parents=True)
    (d / "precious.txt").write_text("x")
    return d


def test_claim_marks_a_new_dir_and_accepts_it_again(tmp_path):
    d = claim_output_dir(tmp_path / "a" / "b", "eval")
    assert read_marker(d)["kind"] == "eval" and read_marker(d)["made_by"] == "mrest"
    (d / "eval.json").write_text("{}")
    assert claim_output_dir(d, "eval") == d  # non-empty but ours


def test_user_dirs_are_refused_for_writing_and_never_deleted(tmp_path):
    d = _user_dir(tmp_path)
    with pytest.raises(OutputPathError, match="not made by mrest"):
        check_output_dir(d, "eval")
    with pytest.raises(OutputPathError, match="refusing to delete"):
        remove_output_dir(d, "quickstart")
    assert (d / "precious.txt").read_text() == "x" and (d / "sub").is_dir()


def test_remove_needs_the_same_kind_of_marker(tmp_path):
    d = claim_output_dir(tmp_path / "run", "train")
    with pytest.raises(OutputPathError, match="'train' output"):
        remove_output_dir(d, "quickstart")
    assert d.is_dir()
    q = claim_output_dir(tmp_path / "qs", "quickstart")
    (q / "summary.json").write_text("{}")
    remove_output_dir(q, "quickstart")
    assert not q.exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    remove_output_dir(empty, "quickstart")  # an empty dir holds nothing to lose
    remove_output_dir(tmp_path / "absent", "quickstart")


def test_outputs_written_before_the_marker_are_still_writable_but_not_deletable(tmp_path):
    d = tmp_path / "old-eval"
    d.mkdir()
    (d / "eval.json").write_text(json.dumps({}))
    (d / "eval.md").write_text("")
    assert check_output_dir(d, "eval") == d
    with pytest.raises(OutputPathError, match="not made by mrest"):
        remove_output_dir(d, "eval")


def test_files_and_bad_parents(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputPathError, match="is a file"):
        check_output_dir(f, "eval")
    with pytest.raises(OutputPathError, match="is a file"):
        check_output_dir(f / "sub", "eval")
    with pytest.raises(OutputPathError, match="is a directory"):
        check_output_file(tmp_path, "--json")
    with pytest.raises(OutputPathError, match="does not exist"):
        check_output_file(tmp_path / "no" / "x.mp4", "--out")
    with pytest.raises(OutputPathError, match="ending in"):
        check_output_file(tmp_path / "x.txt", "--out", suffixes=(".mp4",))
    made = check_output_file(tmp_path / "new" / "b.json", "--json", make_parent=True)
    assert made.parent.is_dir()


def test_mark_if_new_leaves_existing_dirs_alone(tmp_path):
    d = _user_dir(tmp_path)
    mark_if_new(d, "eval")
    assert not (d / MARKER).exists()
    assert (mark_if_new(tmp_path / "fresh", "eval") / MARKER).is_file()
