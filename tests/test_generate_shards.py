"""`oidviz generate --trials N --shards K`: K files whose union is the N-trial dataset."""

import h5py
import pytest

from oidviz.batch.shards import shard_paths, shard_ranges, stale_shards
from oidviz.cli import main
from oidviz.io import list_trials, load_trial, read_header, save_dataset
from oidviz.synth import SynthConfig, generate_trial

SMALL = ["--trials", "4", "--seed", "3", "--frames", "3000", "--quiet"]


def _shards(folder, k):
    return shard_paths(folder / "a.h5", k)


def test_shards_are_the_unsharded_trials_and_bit_identical(tmp_path, capsys):
    """--trials 4 --shards 3: shards of 1, 1 and 2 trials whose trials are those of
    --trials 4 (arrays and metadata equal, straight plan included), ids unique; the same
    command in another folder writes the same bytes."""
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir()
    two.mkdir()
    for d in (one, two):
        assert main(["generate", *SMALL, "--shards", "3", "--out", str(d / "a.h5")]) == 0
    assert "wrote 3 of 3 shard file(s) a-000.h5 .. a-002.h5" in capsys.readouterr().out
    assert main(["generate", *SMALL, "--out", str(tmp_path / "full.h5")]) == 0
    paths = _shards(one, 3)
    assert [p.name for p in paths] == ["a-000.h5", "a-001.h5", "a-002.h5"]
    ids = [tid for p in paths for tid in list_trials(p)]
    full_ids = list_trials(tmp_path / "full.h5")
    assert ids == full_ids == [f"dhydei-s3-{i:03d}" for i in range(4)]
    assert [len(list_trials(p)) for p in paths] == [1, 1, 2]
    for p in paths:
        for tid in list_trials(p):
            assert load_trial(p, tid).equals(load_trial(tmp_path / "full.h5", tid)), tid
    assert "shard 2 of 3, trials 2..3" in read_header(paths[2])["description"]
    for a, b in zip(paths, _shards(two, 3), strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


@pytest.mark.slow
def test_shards_on_a_local_cluster_equal_in_process(tmp_path, capsys):
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    there.mkdir()
    assert main(["generate", *SMALL, "--shards", "2", "--out", str(here / "a.h5")]) == 0
    argv = ["generate", *SMALL, "--shards", "2", "--out", str(there / "a.h5")]
    assert main([*argv, "--workers", "2"]) == 0
    assert "on 2 local workers (2 threads; start-up" in capsys.readouterr().out
    for a, b in zip(_shards(here, 2), _shards(there, 2), strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_shard_layout_and_bad_arguments(tmp_path, capsys):
    assert shard_ranges(10, 4) == [(0, 2), (2, 5), (5, 7), (7, 10)]
    assert shard_paths(tmp_path / "x.h5", 1) == [tmp_path / "x.h5"]
    assert shard_paths(tmp_path / "x.h5", 1001)[-1].name == "x-1000.h5"
    for name in ("x-000.h5", "x-001.h5", "x-002.h5", "x-extra.h5", "y-003.h5"):
        (tmp_path / name).write_bytes(b"")
    # an earlier run's third shard is named, other files are not
    assert stale_shards(tmp_path / "x.h5", shard_paths(tmp_path / "x.h5", 2)) == [
        tmp_path / "x-002.h5"
    ]
    out = str(tmp_path / "a.h5")
    for argv, msg in (
        (["--shards", "0"], "--shards: expected 1 to 4 (--trials), got 0"),
        (["--shards", "5"], "--shards: expected 1 to 4 (--trials), got 5"),
        (["--shards", "2", "--workers", "0"], "--workers: expected a positive integer"),
        (["--workers", "2", "--scheduler", "tcp://x:1"], "--workers and --scheduler"),
    ):
        capsys.readouterr()
        assert main(["generate", *SMALL, "--out", out, *argv]) == 2, argv
        assert msg in capsys.readouterr().err, argv
    assert not list(tmp_path.glob("a*.h5"))


def test_file_bytes_do_not_depend_on_when_python_frees_the_datasets(tmp_path, monkeypatch):
    """A Dask worker's sampling profiler holds frames, so an h5py dataset object may be
    freed (closed) later than usual; the chunks are allocated at creation all the same
    (this made a --workers shard differ in layout from the in-process one, arrays equal)."""
    trial = generate_trial(3, 0, SynthConfig(n_frames=3000))
    save_dataset(tmp_path / "a.h5", [trial])
    held = []
    create = h5py.Group.create_dataset

    def create_and_hold(self, *args, **kw):
        held.append(create(self, *args, **kw))
        return held[-1]

    monkeypatch.setattr(h5py.Group, "create_dataset", create_and_hold)
    save_dataset(tmp_path / "b.h5", [trial])
    held.clear()
    assert (tmp_path / "a.h5").read_bytes() == (tmp_path / "b.h5").read_bytes()
