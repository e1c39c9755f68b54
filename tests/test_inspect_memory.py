"""tools/inspect_memory.py: the heat map of picks and attention mass, its JSON, both sources."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from _scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_test=2",
         "data.synthetic.eval_frames=4", "data.synthetic.degraded_prob=0.5"]


@pytest.fixture(scope="module")
def inspect():
    return load_script("tools/inspect_memory.py", "inspect_memory_script")


def test_mass_matrix_places_mass_at_picked_frames(inspect):
    picked = np.array([[0, 1], [2, -1], [1, 2]])
    mass = np.array([[0.7, 0.3], [1.0, 0.0], [0.4, 0.6]])
    mat = inspect.mass_matrix(picked, mass, 3)
    assert mat[0, 0] == 0.7 and mat[1, 0] == 0.3 and mat[2, 1] == 1.0 and mat[2, 2] == 0.6
    assert np.isnan(mat[0, 1]) and np.isnan(mat[0, 2])  # not picked
    img = inspect.draw_matrix(mat, 1.0, np.array([False, True, False]))
    cell = inspect.CELL
    assert img.shape == (3 * cell + 3, 3 * cell + 3, 3)
    assert tuple(img[3 + cell + 1, 0]) == inspect.MARK  # degraded frame 1 marked on the y axis
    assert tuple(img[3 + 1, 3 + cell + 1]) == inspect.NOT_PICKED  # (m=0, t=1) not picked


def test_flagged_picks_by_hand(inspect):
    # 4 frames, frame 2 dropped; one read-out, K = 2
    record = {
        "picked": [[[0, 2], [1, 2], [2, 1], [3, -1]]],
        "mass": [[[0.6, 0.4], [0.5, 0.5], [0.9, 0.1], [1.0, 0.0]]],
        "confidence": [[0.8, 0.7, 0.1, 0.6]],
    }
    out = inspect.flagged_picks(record, np.array([False, False, True, False]))
    # clean queries 0, 1, 3 read 1 + 1 + 0 slots other than their own: 2 of them hold frame 2
    assert out["pick_rate"] == 1.0 and out["chance"] == pytest.approx(1 / 3)
    assert out["mass"] == pytest.approx((0.4 + 0.5 + 0.0) / 3)
    assert out["u_flagged"] == pytest.approx(0.1) and out["u_clean"] == pytest.approx(0.7)
    assert inspect.flagged_picks(record, np.zeros(4, bool)) == {}


def test_dropout_probe_report(inspect, tmp_path):
    report = inspect.main(["--init", str(ROOT / "configs" / "train" / "synthetic.yaml"), "--set", *SMALL,
                           "data.synthetic.dropout_prob=1.0", "--frames", "4", "--iters", "2", "--out", str(tmp_path)])
    assert report["dropout"] == [False, True, False, True]
    quarter = report["dropout_picks"]["1/4"]
    assert 0.0 <= quarter["pick_rate"] <= 1.0 and quarter["chance"] == pytest.approx(2 / 3)  # queries 0 and 2: 2 of their 3 others
    assert 0.0 < quarter["u_flagged"] < 1.0 and len(report["scales"]["1/4"]["confidence"][0]) == 4


def test_knockout_reports_the_epe_with_the_read_out_off(inspect, tmp_path):
    """alpha = 0 (a fresh model): the read-out adds nothing, so on == off exactly; alpha = 0.5: it
    changes the prediction, and the knock-out restores it afterwards."""
    args = ["--init", str(ROOT / "configs" / "train" / "synthetic.yaml"), "--frames", "4", "--iters", "2",
            "--knockout", "--out", str(tmp_path), "--set", *SMALL, "data.synthetic.dropout_prob=1.0",
            "data.synthetic.degraded_prob=0.0", "eval.kernel_size=4", "eval.iters=2"]
    closed = inspect.main(args)["knockout"]
    assert set(closed) == {"dropout", "dropout_off", "clean", "clean_off"}
    assert closed["dropout"] == closed["dropout_off"] and closed["clean"] == closed["clean_off"]
    opened = inspect.main(args + ["model.memory.alpha_init=0.5"])["knockout"]
    assert opened["dropout"] != opened["dropout_off"] and opened["dropout_off"] == pytest.approx(closed["dropout"], abs=1e-4)


def test_readout_knocked_out_zeroes_and_restores_every_alpha():
    import torch

    from ppmstereo.config import load_config
    from ppmstereo.memory import AttentionMemory, readout_knocked_out
    from ppmstereo.networks import build_model

    cfg = load_config(str(ROOT / "configs" / "train" / "synthetic.yaml"), [*SMALL, "model.memory.alpha_init=0.3"])
    model = build_model(cfg.model)
    alphas = [m.alpha for m in model.modules() if isinstance(m, AttentionMemory)]
    with readout_knocked_out(model) as n:
        assert n == 3 and all(float(a.detach()) == 0.0 for a in alphas)
    assert all(float(a.detach()) == pytest.approx(0.3) for a in alphas)
    with pytest.raises(RuntimeError), readout_knocked_out(model):
        raise RuntimeError("restored on errors too")
    assert all(float(a.detach()) == pytest.approx(0.3) for a in alphas) and alphas[0].requires_grad


def test_init_model_writes_png_and_json(inspect, tmp_path, capsys):
    report = inspect.main(["--init", str(ROOT / "configs" / "train" / "synthetic.yaml"), "--set", *SMALL,
                           "model.memory.k=2", "--frames", "4", "--iters", "2", "--clips", "0", "1",
                           "--out", str(tmp_path)])
    name = report["sequence"]
    img = cv2.imread(str(tmp_path / f"memory_{name}.png"))
    assert img is not None and img.shape[0] > 50 and img.shape[1] > 50
    saved = json.loads((tmp_path / f"memory_{name}.json").read_text())
    assert set(saved["summary"]) == {"1/16", "1/8", "1/4"} and saved["clips"] == [0, 1]
    quarter = saved["scales"]["1/4"]
    assert len(quarter["picked"]) == 2 and len(quarter["picked"][0]) == 4  # N=2 at 1/4, T=4
    assert all(len(row) == 2 for row in quarter["picked"][0])  # K=2
    assert saved["summary"]["1/4"]["alpha"] == 0.0 and len(saved["degraded"]) == 4
    assert "1/4" in capsys.readouterr().out


def test_checkpoint_source_and_no_memory(inspect, tmp_path, capsys):
    from ppmstereo.checkpoint import save_checkpoint
    from ppmstereo.config import load_config
    from ppmstereo.networks import build_model

    cfg = load_config(str(ROOT / "configs" / "train" / "synthetic.yaml"), [*SMALL, "model.memory.policy=none"])
    model = build_model(cfg.model)
    path = tmp_path / "run" / "checkpoints" / "last.pt"
    save_checkpoint(path, {"config": OmegaConf.to_container(cfg), "model": model.state_dict(), "step": 0})
    report = inspect.main([str(path), "--frames", "3", "--iters", "2"])
    out_dir = tmp_path / "run" / "inspect"
    assert (out_dir / f"memory_{report['sequence']}.json").is_file()
    assert not list(out_dir.glob("*.png")) and report["summary"] == {}
    assert "has no read-out" in capsys.readouterr().out
