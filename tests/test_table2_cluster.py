"""Table 2 on a cluster: a recipe and an ablation delta stack with repeated --config, one run per
row and seed by train.py, scored by evaluate.py, collected by ``ablate.py --collect`` into the
seeded, paired table."""

import json
from pathlib import Path

from _scripts import load_script
from ppmstereo.cli import parse_config

ROOT = Path(__file__).resolve().parents[1]
TINY = ["data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
        "data.synthetic.num_train=2", "model.train_iters=2", "train.batch_size=1", "train.steps=1",
        "train.val_every=-1", "train.image_every=0"]
EVAL = ["data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_test=1",
        "data.synthetic.eval_frames=3", "eval.iters=2", "eval.baselines=false"]


def test_repeated_configs_merge_in_order():
    recipe, delta = ROOT / "configs/train/synthetic.yaml", ROOT / "configs/ablation/k3.yaml"
    cfg, _ = parse_config(["--config", str(recipe), "--config", str(delta)], None, "t")
    alone, _ = parse_config(["--config", str(recipe)], None, "t")
    assert cfg.model.memory.k == 3 and alone.model.memory.k != 3
    assert cfg.train.steps == alone.train.steps and cfg.model.hidden_dim == alone.model.hidden_dim
    default, _ = parse_config([], str(recipe), "t")
    assert default.model.memory.k == alone.model.memory.k  # without --config: the default file


def test_rows_trained_and_scored_apart_collect_into_the_paired_table(tmp_path, capsys):
    train, evaluate = load_script("train.py", "train_t2"), load_script("evaluate.py", "evaluate_t2")
    runs = []
    for row in ("buffer_none", "buffer_ppm"):
        for seed in (0, 1):
            name = f"{row}_seed{seed}"
            train.main(["--config", str(ROOT / "configs/train/synthetic.yaml"),
                        "--config", str(ROOT / f"configs/ablation/{row}.yaml"),
                        *TINY, f"run.dir={tmp_path}", f"run.name={name}", f"train.seed={seed}"])
            evaluate.main([f"checkpoint={tmp_path / name / 'checkpoints' / 'last.pt'}", *EVAL])
            runs.append(tmp_path / name)
    capsys.readouterr()
    ablate = load_script("scripts/ablate.py", "ablate_t2")
    rows = ablate.main(["--collect", *map(str, runs), "--reference", "buffer_none", "--out", str(tmp_path / "t")])
    assert [(r["config"], r["seed"]) for r in rows] == [("buffer_none", 0), ("buffer_none", 1),
                                                        ("buffer_ppm", 0), ("buffer_ppm", 1)]
    assert rows[2]["memory"]["policy"] == "ppm" and rows[0]["memory"]["policy"] == "none"
    saved = json.loads((tmp_path / "t" / "ablation_seeds.json").read_text())
    assert [p["config"] for p in saved["paired"]][:1] == ["buffer_ppm"]
    assert all(len(p["differences"]) == 2 for p in saved["paired"])
    assert "Paired per seed" in capsys.readouterr().out
