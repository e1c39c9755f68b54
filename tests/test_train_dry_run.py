"""``train.py --dry-run``: the mixture, its shares, the global batch, clips seen, projected time."""

from pathlib import Path

import pytest

import train
from ppmstereo.config import load_config
from ppmstereo.errors import UserError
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
    _dr_tree(dr, "test", seqs=(("seq_t", 40),))  # the release recipe validates on DR test
    overrides = [f"data.roots.sceneflow={sf}", f"data.roots.dynamic_replica={dr}", f"run.dir={tmp_path / 'runs'}"]
    cfg = load_config(str(ROOT / "configs" / "train" / "ppmstereo_release.yaml"), overrides)
    plan = plan_recipe(cfg, gpus=8)
    names = [name for name, _ in plan.parts]
    assert names == ["sceneflow train [final] x50", "dynamic_replica train x50",
                     "dynamic_replica valid windows=tiled x50"]
    counts = [n for _, n in plan.parts]
    # SceneFlow: 10 frames -> 5-frame clips, forward and reversed; DR valid: 12 frames -> 2 windows
    assert counts[2] == 50 * 2 and all(n % 50 == 0 for n in counts)
    assert plan.global_batch == 16 and plan.clips_seen == 200_000 * 16
    release = ["--config", str(ROOT / "configs" / "train" / "ppmstereo_release.yaml"), "--dry-run", "--gpus", "4"]
    # a fresh run of the paper presets needs the frozen ConvNeXt-V2's weights: refused now, not
    # after DDP start-up and the data build
    with pytest.raises(UserError, match=r"model\.context\.weights=.*facebookresearch/ConvNeXt-V2"):
        train.main([*release, *overrides])
    weights = tmp_path / "converted.pt"
    weights.write_bytes(b"")  # the dry run checks that the file is there; training reads it
    train.main([*release, *overrides, f"train.init_weights={weights}", "train.accumulate_steps=2"])
    out = capsys.readouterr().out
    assert "global batch   16 = 4 GPUs x 4 clips (micro-batches of 2 x 2)" in out and "5.0 days" in out
    assert "dynamic_replica valid windows=tiled x50" in out and "%" in out
    run_dir = (tmp_path / "runs" / "ppmstereo_release").resolve()
    assert f"run directory  {run_dir}: starts fresh from train.init_weights={weights}" in out
    assert "validation     dynamic_replica test: 1 of 1 sequences, every 10000 steps and at the end" in out
    assert not run_dir.exists()  # nothing trained, nothing written


def test_dry_run_names_a_missing_dataset_root(tmp_path):
    cfg = load_config(str(ROOT / "configs" / "train" / "dr_sceneflow.yaml"),
                      [f"data.roots.sceneflow={tmp_path / 'nowhere'}"])
    with pytest.raises(FileNotFoundError, match="nowhere"):
        plan_recipe(cfg, gpus=8)


def test_dry_run_says_resume_refusal_and_a_missing_validation_split(tmp_path, capsys):
    """Against a real run: where it resumes, what a changed option would be refused for, and a
    validation split that is not there."""
    base = ["data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
            "data.synthetic.num_train=2", "model.train_iters=1", "train.batch_size=1", "train.steps=1",
            "train.val_every=-1", "train.device=cpu", f"run.dir={tmp_path}", "run.name=r"]
    train.main(base)
    train.main(["--dry-run", "--gpus", "1", *base, "train.steps=5"])
    out = capsys.readouterr().out
    assert "resumes checkpoints/last.pt at step 1 (changed: train.steps: 1 -> 5)" in out
    from ppmstereo.training.resume_check import ResumeMismatch

    with pytest.raises(ResumeMismatch, match="train.lr: 0.002 -> 0.1"):
        train.main(["--dry-run", "--gpus", "1", *base, "train.lr=0.1"])
    cfg = load_config(str(ROOT / "configs" / "train" / "dr_sceneflow.yaml"),
                      [f"data.roots.dynamic_replica={tmp_path / 'no_dr'}", "model.context.kind=split",
                       f"run.dir={tmp_path}"])
    from ppmstereo.training.dry_run import check_launch

    with pytest.raises(FileNotFoundError, match="no_dr"):
        check_launch(cfg, gpus=8)


def test_estimate_memory_only_behind_its_flag(tmp_path, capsys):
    base = ["data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
            "model.train_iters=1", "train.batch_size=1", f"run.dir={tmp_path}", "--gpus", "1"]
    train.main(["--dry-run", *base])
    assert "step memory" not in capsys.readouterr().out
    train.main(["--dry-run", "--estimate-memory", *base])
    out = capsys.readouterr().out
    assert "MiB per GPU, estimated on fake tensors (1 x 2 x 32x64, none, activation checkpointing off" in out
    assert "run directory" in out and "starts fresh" in out and not (tmp_path / "synthetic_tiny").exists()


RECIPES = ["sceneflow", "dr_sceneflow", "dynamicstereo_sceneflow", "dynamicstereo_dr_sceneflow",
           "ppmstereo_release", "synthetic"]


@pytest.fixture(scope="module")
def fake_roots(tmp_path_factory):
    """SceneFlow (both passes, train and test) and Dynamic Replica (train, valid, test) trees."""
    root = tmp_path_factory.mktemp("roots")
    sf, dr = root / "sf", root / "dr"
    passes = ("clean", "final")
    _sf_sequence(sf, "FlyingThings3D", "TRAIN/A/0000", 6, passes=passes)
    for i in range(40):  # the 40 held-out TEST sequences DynamicStereo validates on
        _sf_sequence(sf, "FlyingThings3D", f"TEST/A/{i:04d}", 2, passes=passes)
    _sf_sequence(sf, "Monkaa", "a_rain_of_stones_x2", 5, passes=passes)
    _sf_sequence(sf, "Driving", "15mm_focallength/scene_forwards/fast", 5, passes=passes)
    _dr_tree(dr, "train", seqs=(("seq_a", 10),))
    _dr_tree(dr, "valid", seqs=(("seq_v", 40),))
    _dr_tree(dr, "test", seqs=(("seq_t", 40),))
    weights = root / "converted.pt"
    weights.write_bytes(b"")
    return [f"data.roots.sceneflow={sf}", f"data.roots.dynamic_replica={dr}", f"run.dir={root / 'runs'}"], weights


@pytest.mark.parametrize("recipe", RECIPES)
def test_every_shipped_recipe_dry_runs_on_a_fake_tree(recipe, fake_roots, capsys):
    overrides, weights = fake_roots
    cfg = load_config(str(ROOT / "configs" / "train" / f"{recipe}.yaml"), overrides)
    args = ["--config", str(ROOT / "configs" / "train" / f"{recipe}.yaml"), "--dry-run", *overrides]
    if cfg.model.context.kind == "convnext_v2_fpn":  # needs its frozen weights: refused, then given
        with pytest.raises(UserError, match="model.context.weights"):
            train.main(args)
        capsys.readouterr()
        args.append(f"train.init_weights={weights}")
    train.main(args)
    out = capsys.readouterr().out
    print(f"--- {recipe}\n{out}")
    assert "global batch" in out and "run directory" in out and "validation     " in out
    assert cfg.train.device == ("auto" if recipe == "synthetic" else "cuda")
