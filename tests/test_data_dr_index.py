"""Dynamic Replica at full size, checked on scaled-down trees: the dataset keeps per-frame arrays
(not the annotation dicts), checks files by folder listing once and caches the result keyed by
the annotation file, shares it across ranks, and a missing depth file in a training split fails
when the dataset is built, naming the file. Full-size numbers: docs/benchmarks.md."""

import gc
import gzip
import json
import os
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import torch.multiprocessing as mp

from _scripts import load_script
from ppmstereo.config import load_config
from ppmstereo.data import build_dataset, io
from ppmstereo.data.dynamic_replica import ClipTable, DynamicReplica
from ppmstereo.data.errors import DatasetFormatError
from test_data_loaders import _dr_tree

startup = load_script("tools/measure_dr_startup.py", "measure_dr_startup_test")


@pytest.fixture
def counted(monkeypatch):
    """Counts of folder listings and of per-file ``stat`` calls on images and depth maps."""
    counts = {"scandir": 0, "file_stat": 0}
    real_scandir, real_stat = os.scandir, os.stat

    def scandir(path="."):
        counts["scandir"] += 1
        return real_scandir(path)

    def stat(path, *args, **kwargs):
        if any(part in str(path) for part in ("/images/", "/depths/")):
            counts["file_stat"] += 1
        return real_stat(path, *args, **kwargs)

    monkeypatch.setattr(os, "scandir", scandir)
    monkeypatch.setattr(os, "stat", stat)
    return counts


def test_the_dataset_keeps_arrays_not_annotations(tmp_path):
    startup.build_tree(tmp_path, sequences=6, frames=25)
    index = tmp_path / "train" / "frame_annotations_train.jgz"
    gc.collect()
    tracemalloc.start()
    raw = io.load_dr_annotations(index)
    raw_bytes = tracemalloc.get_traced_memory()[0]
    del raw
    gc.collect()
    tracemalloc.stop()
    tracemalloc.start()
    ds = DynamicReplica(tmp_path, "train", sample_len=5, index_cache=False)
    kept = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    annotations = 6 * 25 * 2
    assert raw_bytes / annotations > 2000  # the raw dicts: kilobytes each
    assert kept / annotations < 400 and kept < raw_bytes / 10, (kept, raw_bytes)
    assert isinstance(ds.clips, ClipTable) and len(ds) == 6 * len(range(0, 20, 3))
    clip = ds.clips[4]  # built on demand, with the frame's scale: fx * B = 1.87124 * min(720, 1280) / 2 * 0.05
    assert clip.sequence == "000000-0_obj" and clip.frames[0] == 12 and len(clip.frames) == 5
    assert clip.left[0] == tmp_path / "train/000000-0_obj_source_left/images/000000-0_obj_source_left-0012.png"
    assert clip.extra["scale"] == pytest.approx(1.8712403774261475 * 360 * 0.05)
    assert clip.disparity[0].name == "000000-0_obj_source_left_0012.geometric.png"


def test_files_are_listed_once_and_the_result_cached(tmp_path, counted):
    _dr_tree(tmp_path, "train", seqs=(("seq_a", 9), ("seq_b", 9)))
    first = DynamicReplica(tmp_path, "train", sample_len=3)
    # left images, right images, left depths of two sequences: six listings, no stat per file
    assert counted == {"scandir": 6, "file_stat": 0}
    assert (tmp_path / "train" / ".ppmstereo_index_train.npz").is_file()
    again = DynamicReplica(tmp_path, "train", sample_len=3)
    assert counted == {"scandir": 6, "file_stat": 0}  # the requeue read the cache
    assert [c.frames for c in again.clips] == [c.frames for c in first.clips]
    assert again[1]["disparity"].equal(first[1]["disparity"])
    # the key is the annotation file: a rewritten index is read and checked again
    path = tmp_path / "train" / "frame_annotations_train.jgz"
    anns = io.load_dr_annotations(path)
    with gzip.open(path, "wt", encoding="utf8") as f:
        json.dump([a for a in anns if a["sequence_name"] == "seq_a"], f)
    assert len(DynamicReplica(tmp_path, "train", sample_len=3)) == len(first) // 2
    assert counted["scandir"] == 9


def test_a_torn_cache_is_rebuilt_and_a_read_only_split_caches_in_the_user_cache(tmp_path, monkeypatch, counted):
    _dr_tree(tmp_path, "valid", seqs=(("seq_a", 4),))
    DynamicReplica(tmp_path, "valid", sample_len=4)
    cached = tmp_path / "valid" / ".ppmstereo_index_valid.npz"
    cached.write_bytes(b"torn")
    assert len(DynamicReplica(tmp_path, "valid", sample_len=4)) == 1 and counted["scandir"] == 6
    assert cached.stat().st_size > 100  # rewritten
    cached.unlink()
    cached.mkdir()  # the cache cannot be written next to the index (as on a read-only dataset)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    DynamicReplica(tmp_path, "valid", sample_len=4)
    assert len(list((tmp_path / "xdg" / "ppmstereo").glob("dynamic_replica_*.npz"))) == 1
    before = counted["scandir"]
    DynamicReplica(tmp_path, "valid", sample_len=4)
    assert counted["scandir"] == before


def test_a_problem_is_raised_for_its_sequence_and_never_cached(tmp_path):
    _dr_tree(tmp_path, "test", seqs=(("seq_a", 4), ("seq_b", 4)))
    image = next((tmp_path / "test/seq_b_source_right/images").glob("*0002.png"))
    data = image.read_bytes()
    image.unlink()
    with pytest.raises(FileNotFoundError, match="seq_b_source_right-0002.png"):
        DynamicReplica(tmp_path, "test", sample_len=4)
    assert len(DynamicReplica(tmp_path, "test", sample_len=4, sequences=["seq_a"])) == 1  # the other reads
    assert not (tmp_path / "test" / ".ppmstereo_index_test.npz").exists()
    image.write_bytes(data)
    assert len(DynamicReplica(tmp_path, "test", sample_len=4)) == 2


def test_a_missing_depth_file_in_a_training_split_fails_at_build(tmp_path):
    _dr_tree(tmp_path, "valid", seqs=(("seq_a", 10),), with_depth=False)
    assert "disparity" not in DynamicReplica(tmp_path, "valid", sample_len=5, windows="tiled")[0]  # evaluation
    (tmp_path / "c.yaml").write_text(
        f"data:\n  roots: {{dynamic_replica: {tmp_path}}}\n"
        "  train:\n    - {name: dynamic_replica, split: valid, sample_len: 5, windows: tiled}\n")
    with pytest.raises(FileNotFoundError, match=r"data.train\[0\] \(dynamic_replica, split 'valid'\).*"
                                                 r"seq_a_source_left_0000.geometric.png not found"):
        build_dataset(load_config(str(tmp_path / "c.yaml")).data, "train")
    _dr_tree(tmp_path, "train", seqs=(("seq_a", 6),))
    next((tmp_path / "train/seq_a_source_left/depths").glob("*0003.geometric.png")).unlink()
    with pytest.raises(DatasetFormatError, match="5/6 frames .*frame 3: .*seq_a_source_left_0003.geometric.png"):
        DynamicReplica(tmp_path, "train", sample_len=2)


def _rank(rank: int, root: str, init: str, out: str) -> None:
    import torch.distributed as dist

    from ppmstereo.training.distributed import DistInfo, main_process_first

    dist.init_process_group("gloo", init_method=f"file://{init}", rank=rank, world_size=2)
    calls, real = [0], os.scandir

    def scandir(path="."):
        calls[0] += 1
        return real(path)

    os.scandir = scandir
    with main_process_first(DistInfo(rank=rank, world_size=2)):
        n = len(DynamicReplica(root, "train", sample_len=3))
    Path(out, f"{rank}.json").write_text(json.dumps({"listings": calls[0], "clips": n}))
    dist.destroy_process_group()


def test_two_ranks_check_the_files_once(tmp_path):
    _dr_tree(tmp_path, "train", seqs=(("seq_a", 9),))
    mp.start_processes(_rank, args=(str(tmp_path), str(tmp_path / "init"), str(tmp_path)), nprocs=2,
                       start_method="fork")
    ranks = [json.loads((tmp_path / f"{r}.json").read_text()) for r in (0, 1)]
    assert ranks[0] == {"listings": 3, "clips": 2} and ranks[1] == {"listings": 0, "clips": 2}


def test_a_frame_whose_size_is_not_the_index_s_is_named(tmp_path):
    _dr_tree(tmp_path, "test", seqs=(("seq_a", 3),), with_depth=False)
    for image in (tmp_path / "test").glob("seq_a_source_*/images/*.png"):  # every frame, both views
        io.write_image(image, np.zeros((10, 12, 3), np.uint8))
    ds = DynamicReplica(tmp_path, "test", sample_len=3)
    with pytest.raises(DatasetFormatError, match=r"seq_a_source_left-0000.png: decoded size \(10, 12\) != image.size \(8, 12\)"):
        ds[0]
