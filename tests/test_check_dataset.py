"""``scripts/check_dataset.py`` finds truncated PNG / PFM / gzip files in fake trees of the real formats."""

from pathlib import Path

from _scripts import load_script
from ppmstereo.config import load_config
from test_data_loaders import _dr_tree, _sf_tree

ROOT = Path(__file__).resolve().parents[1]


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _config(tmp_path: Path, splits: str) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(
        "data:\n  train:\n    - {name: sceneflow, split: train, sample_len: 3}\n"
        "    - {name: dynamic_replica, split: train, sample_len: 3}\n"
        f"  val:\n    - {{name: dynamic_replica, split: valid, sample_len: 3}}\n"
        f"  roots: {{sceneflow: {tmp_path / 'sf'}, dynamic_replica: {tmp_path / 'dr'}}}\n"
    )
    return path


def test_structural_and_full_modes_and_shards(tmp_path, capsys):
    check = load_script("scripts/check_dataset.py", "check_dataset")
    _sf_tree(tmp_path / "sf")
    _dr_tree(tmp_path / "dr", "train")
    _dr_tree(tmp_path / "dr", "valid")
    config = str(_config(tmp_path, "train val"))
    assert check.main(["--config", config]) == 0
    png = tmp_path / "sf" / "Monkaa" / "frames_cleanpass" / "a_rain_of_stones_x2" / "left" / "0007.png"
    pfm = tmp_path / "sf" / "Monkaa" / "disparity" / "a_rain_of_stones_x2" / "left" / "0008.pfm"
    _truncate(png)
    _truncate(pfm, 0.9)
    _truncate(tmp_path / "dr" / "valid" / "frame_annotations_valid.jgz")
    capsys.readouterr()
    assert check.main(["--config", config, "--out", str(tmp_path / "bad.json")]) == 1
    out = capsys.readouterr().out
    assert "truncated PNG" in out and "0007.png" in out
    assert "0008.pfm" in out and "needs" in out
    assert "data.val: dynamic_replica valid" in out  # the corrupt index fails the build, named
    assert len((tmp_path / "bad.json").read_text()) > 10
    # A PNG whose ends are intact but whose header is broken (width 0) passes the cheap check, not --full.
    depth = tmp_path / "dr" / "train" / "seq_a_source_left" / "depths" / "seq_a_source_left_0000.geometric.png"
    data = bytearray(depth.read_bytes())
    data[16:20] = bytes(4)
    depth.write_bytes(bytes(data))
    capsys.readouterr()
    check.main(["--config", config, "--splits", "train"])
    assert depth.name not in capsys.readouterr().out
    check.main(["--config", config, "--splits", "train", "--full"])
    assert depth.name in capsys.readouterr().out
    # shards partition the files
    counts = []
    for i in range(3):
        check.main(["--config", config, "--splits", "train", "--shard", f"{i}/3"])
        first = capsys.readouterr().out.splitlines()[0]
        counts.append(int(first.split("checking ")[1].split()[0]))
    total = int(first.split()[0])
    assert sum(counts) == total and max(counts) - min(counts) <= 1
    assert check.main(["--config", config, "--shard", "3/3"]) == 2
    # the procedural dataset reads no files: nothing to check, all good
    assert check.main(["--config", str(ROOT / "configs" / "train" / "synthetic.yaml")]) == 0


def test_the_splits_are_those_the_config_reads(tmp_path, capsys):
    """An eval preset checks its test split (a truncated final-pass frame is found); a training
    config checks train and val, val only while validation is on; a complete tree with two of
    Sintel's scenes passes."""
    from test_data_loaders import _sintel_tree

    check = load_script("scripts/check_dataset.py", "check_dataset_splits")
    _sintel_tree(tmp_path / "sintel")
    args = ["--config", str(ROOT / "configs/eval/sintel_final.yaml"), f"data.roots.sintel={tmp_path / 'sintel'}"]
    assert check.main(args) == 0
    assert "files in test;" in capsys.readouterr().out
    _truncate(tmp_path / "sintel" / "training" / "final_left" / "market_2" / "frame_0002.png")
    assert check.main(args) == 1 and "final_left/market_2/frame_0002.png" in capsys.readouterr().out
    assert check.main(["--config", str(ROOT / "configs/eval/sintel_clean.yaml"),
                       f"data.roots.sintel={tmp_path / 'sintel'}"]) == 0  # the clean pass reads no final frame
    train = load_config(str(ROOT / "configs/train/synthetic.yaml"))
    assert check.splits_read(train) == ["train", "val"]
    assert check.splits_read(load_config(str(ROOT / "configs/train/synthetic.yaml"), ["train.val_every=-1"])) == ["train"]
    capsys.readouterr()
    try:
        check.parse_args(["--help"])
    except SystemExit:
        pass
    assert "test for a config that sets eval.name" in " ".join(capsys.readouterr().out.split())
