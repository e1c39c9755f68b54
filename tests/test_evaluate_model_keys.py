"""evaluate.py: given model.* keys apply to the checkpoint's model (or refuse, naming the key), and
results never collide (per checkpoint and preset) nor overwrite one another without asking."""

import json
from pathlib import Path

import pytest

from _scripts import load_script
from ppmstereo.cli import run_cli
from ppmstereo.config import load_config
from ppmstereo.training import run_training

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_test=1",
         "data.synthetic.eval_frames=3", "eval.iters=2", "eval.baselines=false"]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("keys")
    cfg = load_config(str(ROOT / "configs/train/synthetic.yaml"), [
        "data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
        "data.synthetic.num_train=2", "model.train_iters=2", "train.batch_size=1", "train.steps=1",
        "train.val_every=-1", "train.image_every=0", f"run.dir={root}", "run.name=r"])
    return Path(run_training(cfg)) / "checkpoints" / "last.pt"


def _evaluate(*args):
    return load_script("evaluate.py", "evaluate_keys").main([*args, *SMALL])


def _refused(capsys, *args) -> str:
    with pytest.raises(SystemExit) as info:
        run_cli(lambda: _evaluate(*args))
    assert info.value.code == 2
    return capsys.readouterr().err


def test_a_given_memory_key_is_applied_printed_and_recorded(checkpoint, tmp_path, capsys):
    out = _evaluate(f"checkpoint={checkpoint}", "model.memory.k=3", f"eval.output_dir={tmp_path / 'k3'}")
    assert "model.memory.k: 5 -> 3" in capsys.readouterr().out
    saved = json.loads((tmp_path / "k3" / "result_eval.json").read_text())
    assert saved["model_keys"] == {"model.memory.k": {"checkpoint": 5, "evaluated": 3}}
    assert "aggregate" in saved and out["model"]["model_keys"] == saved["model_keys"]
    # in an eval config file too (with its base), and a key equal to the stored one is no change
    (tmp_path / "k2.yaml").write_text(f"base: [{ROOT / 'configs/eval/synthetic.yaml'}]\nmodel:\n  memory:\n    k: 2\n")
    _evaluate("--config", str(tmp_path / "k2.yaml"), f"checkpoint={checkpoint}", "model.memory.policy=ppm",
              f"eval.output_dir={tmp_path / 'k2'}")
    assert json.loads((tmp_path / "k2" / "result_eval.json").read_text())["model_keys"] == {
        "model.memory.k": {"checkpoint": 5, "evaluated": 2}}


def test_keys_that_cannot_apply_are_refused_or_reported(checkpoint, tmp_path, capsys):
    assert "model.test_iters: evaluation uses eval.iters" in _refused(capsys, f"checkpoint={checkpoint}",
                                                                       "model.test_iters=5")
    err = _refused(capsys, f"checkpoint={checkpoint}", "model.encoder.stem_channels=16")
    assert "model.encoder.stem_channels cannot be applied to" in err and "does not load" in err
    _evaluate(f"checkpoint={checkpoint}", "model.memory.alpha_init=0.5", f"eval.output_dir={tmp_path / 'a'}")
    assert "model.memory.alpha_init: 0.0 -> 0.5 does nothing to loaded weights" in capsys.readouterr().out
    assert "model_keys" not in json.loads((tmp_path / "a" / "result_eval.json").read_text())


def test_results_are_per_checkpoint_and_never_overwritten_silently(checkpoint, tmp_path, capsys):
    other = checkpoint.parent / "other.pt"
    other.write_bytes(checkpoint.read_bytes())
    first = Path(_evaluate(f"checkpoint={checkpoint}")["model"]["output_dir"])
    second = Path(_evaluate(f"checkpoint={other}")["model"]["output_dir"])
    run_dir = checkpoint.parent.parent
    assert (first, second) == (run_dir / "eval" / "last" / "synthetic", run_dir / "eval" / "other" / "synthetic")
    err = _refused(capsys, f"checkpoint={checkpoint}")
    assert f"{first / 'result_eval.json'} exists" in err and "eval.overwrite=true" in err
    before = (first / "result_eval.json").stat().st_mtime_ns
    _evaluate(f"checkpoint={checkpoint}", "eval.overwrite=true")
    assert (first / "result_eval.json").stat().st_mtime_ns > before
