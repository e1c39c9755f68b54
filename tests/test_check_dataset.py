"""``scripts/check_dataset.py`` finds truncated PNG / PFM / gzip files in fake trees of the real formats."""

from pathlib import Path

from _scripts import load_script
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
