"""Atomic writes: a failed write leaves no file and no temporary behind."""

import pytest

from platoonmpc.records import atomic_open, software_versions, write_atomic


def test_atomic_write_replaces_whole_file(tmp_path):
    target = tmp_path / "sub" / "out.bin"
    write_atomic(target, b"first")
    write_atomic(target, b"second")
    assert target.read_bytes() == b"second"
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.bin"]


def test_failed_write_keeps_old_content_and_no_temporary(tmp_path):
    target = tmp_path / "out.bin"
    write_atomic(target, b"old")
    with pytest.raises(RuntimeError):
        with atomic_open(target) as fh:
            fh.write(b"partial")
            raise RuntimeError("interrupted")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_versions_name_the_stack():
    v = software_versions()
    assert {"platoonmpc", "python", "numpy", "scipy", "casadi", "scikit-learn"} <= set(v)
