"""Crash-safe writes (oidviz.atomic): old or new content, never torn; no temp files left."""

import os
import stat

import pytest

from oidviz.atomic import atomic_path, atomic_write_text


def test_failed_write_keeps_old_file_and_cleans_up(tmp_path):
    target = tmp_path / "project.json"
    atomic_write_text(target, '{"v": 1}')
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text('{"v": 2, "half')
        raise RuntimeError("crash mid-write")
    assert target.read_text() == '{"v": 1}'
    assert [p.name for p in tmp_path.iterdir()] == ["project.json"]


def test_new_file_gets_normal_mode_and_replacement_keeps_mode(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write_text(target, "x")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    os.chmod(target, 0o640)
    atomic_write_text(target, "y")
    assert stat.S_IMODE(target.stat().st_mode) == 0o640 and target.read_text() == "y"
