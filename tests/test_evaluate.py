"""Evaluator, SGBM baseline, evaluate.py end to end and its one-line user errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from ppmstereo.cli import UserError, run_cli
from ppmstereo.config import load_config
from ppmstereo.evaluation.inference import window_plan
from ppmstereo.evaluation.evaluator import run_evaluation
from ppmstereo.runtime import newest_checkpoint as find_latest_checkpoint
from ppmstereo.evaluation.sgbm import SGBMBaseline, fill_row_holes

from _scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
REQUIRED_KEYS = {"sequences", "aggregate", "zero_tepe", "num_sequences", "num_frames", "output_dir"}


def _textured_pair(frames=2, h=32, w=96, shift=6, seed=0):
    """Left/right views of a smoothed random texture, left(x) = right(x - shift)."""
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(frames, 3, h, w + shift, generator=g) * 255
    base = torch.nn.functional.avg_pool2d(base, 3, 1, 1)
    return base[..., :w].contiguous(), base[..., shift : shift + w].contiguous()


def _sample(name, frames=3, shift=6, right=None):
    left, right_view = _textured_pair(frames, shift=shift, seed=len(name))
    disp = torch.full((frames, 1, *left.shape[-2:]), float(shift))
    disp[1:, :, :4] += 1.0  # some temporal change so TEPE has non-zero entries
    return {
        "left": left,
        "right": right_view if right is None else right,
        "disparity": disp,
        "valid": torch.ones_like(disp, dtype=torch.bool),
        "meta": {"dataset": "fake", "sequence": name, "frames": list(range(frames))},
    }


def _cfg(tmp_path, *overrides):
    base = [f"eval.output_dir={tmp_path / 'out'}", f"run.dir={tmp_path / 'runs'}"]
    return load_config(None, [*base, *overrides])


def _load_evaluate_script():
    return load_script("evaluate.py", "evaluate_script")


def _one_line_exit_2(capsys, fn):
    with pytest.raises(SystemExit) as info:
        run_cli(fn)
    err = capsys.readouterr().err
    assert info.value.code == 2
    # stderr may also hold the tqdm bar's progress; the error itself is one final line
    assert "Traceback" not in err and err.count("error: ") == 1
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: ")
    return last


# ---- SGBM -----------------------------------------------------------------------------------


def test_sgbm_fair_recovers_shift_better_than_plain_at_left_border():
    shift, nd = 6, 16
    left, right = _textured_pair(shift=shift)
    fair = SGBMBaseline(num_disparities=nd, block_size=5, fair=True)(left, right)
    plain = SGBMBaseline(num_disparities=nd, block_size=5, fair=False)(left, right)
    assert fair.shape == plain.shape == (2, 1, 32, 96)
    err_fair = (fair - shift).abs()
    err_plain = (plain - shift).abs()
    assert err_fair[..., nd:].mean() < 0.1  # interior: the known shift
    assert err_fair[..., :nd].mean() < 0.5 < err_plain[..., :nd].mean()  # plain leaves 0 there
    assert (plain[..., : nd - 1] == 0).all() and (fair > 0).all()


def test_fill_row_holes_takes_smaller_neighbour():
    disp = torch.tensor([[0.0, 5.0, 0.0, 0.0, 3.0, 0.0], [0.0] * 6]).numpy()
    valid = disp > 0
    out = fill_row_holes(disp, valid)
    assert out.tolist() == [[5.0, 5.0, 3.0, 3.0, 3.0, 3.0], [0.0] * 6]


def test_sgbm_rejects_bad_parameters():
    with pytest.raises(ValueError, match="odd"):
        SGBMBaseline(block_size=4)
    assert SGBMBaseline(num_disparities=20).num_disparities == 32


# ---- evaluator on an in-memory dataset ----------------------------------------------------


def test_run_evaluation_writes_results(tmp_path, capsys):
    dataset = [_sample("a", frames=3), _sample("b", frames=1)]
    res = run_evaluation(_cfg(tmp_path, "eval.method=sgbm", "eval.sgbm_num_disparities=16"), dataset=dataset)
    assert REQUIRED_KEYS <= set(res)
    assert res["num_sequences"] == 2 and res["num_frames"] == 4
    assert [s["name"] for s in res["sequences"]] == ["fake/a", "fake/b"]
    assert [s["frames"] for s in res["sequences"]] == [3, 1]
    assert res["aggregate"]["disp_epe_mean"] < 1.0
    # temporal keys only from the 3-frame sequence; the zero-prediction TEPE is the GT change (1 px)
    assert res["zero_tepe"] == pytest.approx(1.0)
    saved = json.loads((tmp_path / "out" / "result_eval.json").read_text())
    assert REQUIRED_KEYS <= set(saved) and saved["num_frames"] == 4
    table = (tmp_path / "out" / "results.md").read_text()
    assert "fake/a" in table and "TEPE" in table and "δ3px" in table
    printed = capsys.readouterr().out
    assert "Evaluated 2 sequences, 4 frames" in printed


def test_zero_method_uses_the_same_path(tmp_path):
    dataset = [_sample("a", frames=4), _sample("b", frames=2)]
    res = run_evaluation(_cfg(tmp_path, "eval.method=zero"), dataset=dataset)
    assert res["aggregate"]["disp_temp_epe_mean"] == pytest.approx(res["zero_tepe"])
    assert res["aggregate"] == pytest.approx(res["zero_aggregate"])


def test_max_sequences_and_no_gt_saves_predictions(tmp_path, capsys):
    no_gt = {k: v for k, v in _sample("c", frames=2).items() if k not in ("disparity", "valid")}
    dataset = [no_gt, _sample("a")]
    res = run_evaluation(_cfg(tmp_path, "eval.method=zero", "eval.max_sequences=1"), dataset=dataset)
    assert res["num_sequences"] == 1 and res["num_without_gt"] == 1 and res["aggregate"] == {}
    assert (tmp_path / "out" / "predictions" / "fake_c.npy").is_file()
    assert "limited to the first 1 of 2 by eval.max_sequences" in capsys.readouterr().out


def test_left_right_size_mismatch_is_one_line_error(tmp_path, capsys):
    left, _ = _textured_pair(frames=2)
    bad = _sample("x", frames=2, right=left[..., :-8])
    cfg = _cfg(tmp_path, "eval.method=zero")
    err = _one_line_exit_2(capsys, lambda: run_evaluation(cfg, dataset=[bad]))
    assert "fake/x" in err and "left and right" in err


def test_latest_checkpoint_by_mtime_and_missing(tmp_path):
    with pytest.raises(UserError, match="run train.py first"):
        find_latest_checkpoint(tmp_path / "runs")
    old = tmp_path / "runs" / "old" / "checkpoints" / "last.pt"
    new = tmp_path / "runs" / "new" / "checkpoints" / "last.pt"
    for i, path in enumerate((new, old)):
        path.parent.mkdir(parents=True)
        path.write_bytes(b"x")
        os.utime(path, (1000 + 1000 * (1 - i), 1000 + 1000 * (1 - i)))
    assert find_latest_checkpoint(tmp_path / "runs") == new


# ---- evaluate.py: user errors ---------------------------------------------------------------


def test_cli_errors_are_one_line(tmp_path, capsys):
    script = _load_evaluate_script()
    err = _one_line_exit_2(capsys, lambda: script.main([f"run.dir={tmp_path}", "eval.nope=1"]))
    assert "nope" in err
    err = _one_line_exit_2(capsys, lambda: script.main([f"checkpoint={tmp_path / 'missing.pt'}"]))
    assert "checkpoint not found" in err and "missing.pt" in err
    err = _one_line_exit_2(capsys, lambda: script.main([f"run.dir={tmp_path / 'empty'}"]))
    assert "run train.py first" in err and "empty" in err


def test_missing_dataset_root_exits_2_with_the_whole_message(tmp_path, capsys):
    script = _load_evaluate_script()
    missing = tmp_path / "no_sintel_here"
    with pytest.raises(SystemExit) as info:
        run_cli(lambda: script.main(["--config", str(ROOT / "configs/eval/sintel_clean.yaml"), "eval.method=sgbm",
                                     f"data.roots.sintel={missing}", f"run.dir={tmp_path}"]))
    err = capsys.readouterr().err
    assert info.value.code == 2 and "Traceback" not in err and err.count("error: ") == 1
    assert "no_sintel_here" in err.split("error: ", 1)[1].splitlines()[0]  # the first line names it
    assert "expected layout:" in err  # and the tree the loader expected follows


def test_subprocess_exit_code_and_no_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), f"checkpoint={tmp_path / 'nope.pt'}"],
        capture_output=True, text=True, cwd=tmp_path, timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("error: checkpoint not found") and "Traceback" not in proc.stderr


# ---- evaluate.py end to end with a tiny real model ---------------------------------------------


def _tiny_checkpoint(tmp_path) -> Path:
    from ppmstereo.networks import build_model
    from ppmstereo.checkpoint import save_checkpoint

    cfg = load_config(str(ROOT / "configs/model/ppmstereo_tiny.yaml"), ["run.name=tiny"])
    torch.manual_seed(0)
    model = build_model(cfg.model)
    path = tmp_path / "runs" / "tiny" / "checkpoints" / "last.pt"
    save_checkpoint(path, {"config": OmegaConf.to_container(cfg), "model": model.state_dict(), "step": 0})
    return path


def test_evaluate_py_end_to_end_tiny(tmp_path, capsys):
    ckpt = _tiny_checkpoint(tmp_path)
    script = _load_evaluate_script()
    out = script.main(
        [f"run.dir={tmp_path / 'runs'}", "eval.iters=2", "eval.kernel_size=2", "eval.device=cpu",
         "data.synthetic.num_test=2", "data.synthetic.eval_frames=3",
         "data.synthetic.height=32", "data.synthetic.width=64", "eval.sgbm_num_disparities=16"]
    )
    eval_dir = ckpt.parent.parent / "eval" / "last" / "synthetic"  # per checkpoint and preset
    saved = json.loads((eval_dir / "result_eval.json").read_text())
    assert REQUIRED_KEYS <= set(saved)
    assert saved["num_sequences"] == 2 and saved["num_frames"] == 6
    assert saved["checkpoint"] == str(ckpt) and saved["method"] == "model"
    assert set(saved["aggregate"]) >= {"disp_epe_mean", "disp_epe_bad_3px", "disp_temp_epe_mean"}
    assert (eval_dir / "baselines" / "sgbm" / "result_eval.json").is_file()
    assert (eval_dir / "baselines" / "sgbm_plain" / "result_eval.json").is_file()
    comparison = (eval_dir / "comparison.md").read_text()
    assert "SGBM (fair)" in comparison and "SGBM (plain)" in comparison and "zero prediction" in comparison
    assert set(out) >= {"model", "sgbm", "sgbm_plain", "comparison"}
    assert "Comparison" in capsys.readouterr().out


def test_one_evaluation_checks_the_stored_config_once_and_reads_the_checkpoint_once(tmp_path, monkeypatch):
    import ppmstereo.spec.loader as loader
    from ppmstereo.evaluation.evaluator import run_evaluation

    ckpt = _tiny_checkpoint(tmp_path)
    cfg = load_config(str(ROOT / "configs/eval/synthetic.yaml"), [
        f"checkpoint={ckpt}", "eval.iters=2", "eval.kernel_size=2", "eval.device=cpu", "eval.baselines=false",
        "data.synthetic.num_test=1", "data.synthetic.eval_frames=3", "data.synthetic.height=32",
        "data.synthetic.width=64", f"eval.output_dir={tmp_path / 'out'}"])
    calls = {"check": 0, "load": 0}
    check, load = loader._check, torch.load

    def counted_check(*args, **kwargs):
        calls["check"] += 1
        return check(*args, **kwargs)

    def counted_load(*args, **kwargs):
        calls["load"] += 1
        return load(*args, **kwargs)

    monkeypatch.setattr(loader, "_check", counted_check)
    monkeypatch.setattr(torch, "load", counted_load)
    summary = run_evaluation(cfg)
    assert calls == {"check": 1, "load": 1} and summary["label"] == "PPMStereo (ours)"


# ---- a real loader: a tiny fake Sintel tree ---------------------------------------------------


def _fake_sintel(root: Path, scenes=("alley_1", "market_2"), frames=3, shift=6, bad_right=None):
    """``training/{clean_left,clean_right,disparities,occlusions}/<scene>/frame_XXXX.png`` of a
    textured pair shifted by ``shift``; ``bad_right`` = a scene whose right frames are narrower."""
    from ppmstereo.data import io

    tr = root / "training"
    for k, scene in enumerate(scenes):
        left, right = _textured_pair(frames, seed=k, shift=shift)
        for t in range(frames):
            name = f"frame_{t + 1:04d}.png"
            rgt = right[t] if scene != bad_right else right[t, :, :, :-8]
            io.write_image(tr / "clean_left" / scene / name, left[t].permute(1, 2, 0).byte().numpy())
            io.write_image(tr / "clean_right" / scene / name, rgt.permute(1, 2, 0).byte().numpy())
            disp = torch.full(left.shape[-2:], float(shift)).numpy()
            io.write_sintel_disparity(tr / "disparities" / scene / name, disp)
            io.write_occlusion(tr / "occlusions" / scene / name, disp < 0)


def test_sintel_preset_through_the_real_loader(tmp_path, capsys):
    _fake_sintel(tmp_path / "sintel")
    script = _load_evaluate_script()
    out_dir = tmp_path / "out"
    script.main(
        ["--config", str(ROOT / "configs/eval/sintel_clean.yaml"), "eval.method=sgbm",
         "eval.sgbm_num_disparities=16", f"data.roots.sintel={tmp_path / 'sintel'}",
         f"eval.output_dir={out_dir}"]
    )
    saved = json.loads((out_dir / "result_eval.json").read_text())
    assert saved["num_sequences"] == 2 and saved["num_frames"] == 6
    assert saved["columns"] == ["EPE", "δ3px", "TEPE", "δt1px", "δt3px"]  # Sintel's paper columns
    assert saved["aggregate"]["disp_epe_mean"] < 0.5
    assert "Evaluated 2 sequences, 6 frames" in capsys.readouterr().out


def test_sintel_left_right_size_mismatch_is_one_line_error(tmp_path, capsys):
    _fake_sintel(tmp_path / "sintel", bad_right="market_2")
    script = _load_evaluate_script()
    err = _one_line_exit_2(
        capsys,
        lambda: script.main(
            ["--config", str(ROOT / "configs/eval/sintel_clean.yaml"), "eval.method=zero",
             f"data.roots.sintel={tmp_path / 'sintel'}", f"eval.output_dir={tmp_path / 'out'}"]
        ),
    )
    assert "market_2" in err


@pytest.mark.parametrize("name", ["synthetic_protocol", "sintel_clean", "sintel_final", "dynamic_replica_test"])
def test_eval_presets_follow_the_protocol(name):
    cfg = load_config(str(ROOT / "configs" / "eval" / f"{name}.yaml"))
    assert cfg.eval.name == name.removesuffix("_protocol") and cfg.eval.kernel_size == 20
    if name == "synthetic_protocol":  # the tiny preset's own N (it scored best at the N it trains with)
        tiny = load_config(str(ROOT / "configs" / "model" / "ppmstereo_tiny.yaml")).model
        assert cfg.eval.iters == tiny.test_iters == tiny.train_iters
    else:
        assert cfg.eval.iters == 20
    assert cfg.eval.stride is None and cfg.eval.amp == "none"
    (spec,) = cfg.data.test
    if name.startswith("sintel"):
        assert spec.name == "sintel" and list(spec.passes) == [name.split("_")[1]]
    if name == "dynamic_replica_test":
        assert spec.split == "test" and spec.first_n_frames == 150


def test_the_quick_start_tests_in_windows_of_its_training_clip():
    """configs/eval/synthetic.yaml (evaluate.py's default) slides a window of the default's
    training clip length one frame at a time; otherwise it is the protocol preset."""
    quick = load_config(str(ROOT / "configs" / "eval" / "synthetic.yaml"))
    protocol = load_config(str(ROOT / "configs" / "eval" / "synthetic_protocol.yaml"))
    trained = load_config(str(ROOT / "configs" / "train" / "synthetic.yaml"))
    assert quick.eval.kernel_size == trained.data.synthetic.num_frames == 4 and quick.eval.stride == 1
    assert quick.data.test == protocol.data.test and quick.eval.iters == protocol.eval.iters
    plan = window_plan(trained.data.synthetic.eval_frames, quick.eval.kernel_size, quick.eval.stride)
    kept = [w.keep_end - w.keep_start for w in plan]
    assert sum(kept) == 24 and kept[1:-1] == [1] * (len(plan) - 2)
    # each middle window keeps one frame, with 1 frame before it and 2 after it
    assert all((w.keep_start - w.start, w.end - w.keep_end) == (1, 2) for w in plan[1:-1])


def test_errors_keep_their_help_and_name_their_source(tmp_path, capsys):
    """A missing dataset: the key, the absolute path and the expected tree; a bad override: the
    command line, not the YAML file."""
    evaluate = _load_evaluate_script()
    with pytest.raises(SystemExit):
        run_cli(lambda: evaluate.main(["--config", str(ROOT / "configs/eval/sintel_final.yaml"),
                                       "data.roots.sintel=no_such_dir", f"run.dir={tmp_path}", "eval.method=zero"]))
    err = capsys.readouterr().err
    assert "data.roots.sintel=no_such_dir (" in err and str(Path("no_such_dir").resolve()) in err
    assert "expected layout:" in err and "final_left/<scene>/frame_0001.png" in err
    with pytest.raises(SystemExit):
        run_cli(lambda: evaluate.main(["--config", str(ROOT / "configs/eval/sintel_final.yaml"), "eval.tepe=bogus"]))
    assert "error: command line: eval.tepe must be one of" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("eval:\n  tepe: bogus\n")
    with pytest.raises(SystemExit):
        run_cli(lambda: evaluate.main(["--config", str(bad)]))
    assert f"error: {bad}: eval.tepe must be one of" in capsys.readouterr().err
