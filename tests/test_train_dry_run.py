"""``train.py --dry-run``: the mixture, its shares, the global batch, clips seen, projected time."""

from pathlib import Path

import pytest

import train
from ppmstereo.config import load_config
from ppmstereo.training.dry_run import plan_recipe, seconds_at_paper_pace
from test_data_loaders import _dr_tree, _sf_sequence

ROOT = Path(__file__).resolve().parents[1]


def test_paper_recipe_projects_the_papers_four_and_a_half_days():
    cfg = load_config(str(ROOT / "configs" / "train" / "dr_sceneflow.yaml"), [])
    assert cfg.train.batch_size * 8 == 16  # "8x A100 (batch size = 2)"
    assert seconds_at_paper_pace(cfg) == pytest.approx(4.5 * 86400)
    release = load_config(str(ROOT / "configs" / "train" / "ppmstereo_release.yaml"), [])
    assert seconds_at_paper_pace(release) == pytest.approx(4.5 * 86400 * 200 / 180)


def test_release_recipe_mixture_on_fake_trees(tmp_path, capsys):
    sf, dr = tmp_path / "sf", tmp_path / "dr"
    _sf_sequence(sf, "FlyingThings3D", "TRAIN/A/0000", 10, passes=("final",))
    _sf_sequence(sf, "Monkaa", "a_rain_of_stones_x2", 5, passes=("final",))
    _sf_sequence(sf, "Driving", "15mm_focallength/scene_forwards/fast", 5, passes=("final",))
    _dr_tree(dr, "train", seqs=(("seq_a", 20),))
    _dr_tree(dr, "valid", seqs=(("seq_v", 12),))
    overrides = [f"data.roots.sceneflow={sf}", f"data.roots.dynamic_replica={dr}"]
    cfg = load_config(str(ROOT / "configs" / "train" / "ppmstereo_release.yaml"), overrides)
    plan = plan_recipe(cfg, gpus=8)
    names = [name for name, _ in plan.parts]
    assert names == ["sceneflow train [final] x50", "dynamic_replica train x50",
                     "dynamic_replica valid windows=tiled x50"]
    counts = [n for _, n in plan.parts]
    # SceneFlow: 10 frames -> 5-frame clips, forward and reversed; DR valid: 12 frames -> 2 windows
    assert counts[2] == 50 * 2 and all(n % 50 == 0 for n in counts)
    assert plan.global_batch == 16 and plan.clips_seen == 200_000 * 16
    train.main(["--config", str(ROOT / "configs" / "train" / "ppmstereo_release.yaml"), "--dry-run",
                "--gpus", "4", *overrides])
    out = capsys.readouterr().out
    assert "global batch   8 = 4 GPUs x 2 clips" in out and "5.0 days" in out
    assert "dynamic_replica valid windows=tiled x50" in out and "%" in out
    assert not (ROOT / "runs" / "ppmstereo_release").exists()  # nothing trained, nothing written


def test_dry_run_names_a_missing_dataset_root(tmp_path):
    cfg = load_config(str(ROOT / "configs" / "train" / "dr_sceneflow.yaml"),
                      [f"data.roots.sceneflow={tmp_path / 'nowhere'}"])
    with pytest.raises(FileNotFoundError, match="nowhere"):
        plan_recipe(cfg, gpus=8)
