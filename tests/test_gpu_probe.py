"""The GPU dropout-probe run (tools/gpu_probe.py) rehearsed end to end on a CPU: a few steps,
2 seeds of each of the pair as parallel processes, combined into the paired table."""

import json
import subprocess
import sys

import _runs

SMALL = ["data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=3",
         "data.synthetic.eval_frames=4", "data.synthetic.num_train=4", "data.synthetic.num_test=2",
         "model.train_iters=2", "eval.iters=2", "train.batch_size=1", "train.log_every=1", "train.image_every=0"]


def test_the_probe_runs_the_pair_in_parallel_and_prints_the_paired_table(tmp_path):
    cmd = [sys.executable, str(_runs.REPO / "tools" / "gpu_probe.py"), "--device", "cpu", "--steps", "2",
           "--seeds", "2", "--threads", "1", "--out", str(tmp_path), "--set", *SMALL]
    done = subprocess.run(cmd, env=_runs.env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert "started 4 runs (2 steps each) on cpu" in done.stdout
    assert "the 8-minute target" in done.stdout
    for name in ("blind_ppm_open_seed0", "blind_ppm_open_seed1", "blind_seed0", "blind_seed1"):
        saved = json.loads((tmp_path / name / "ablation.json").read_text())
        assert [r["config"] for r in saved] == [name.rsplit("_seed", 1)[0]]
        assert (tmp_path / name / name / "checkpoints" / "last.pt").is_file()
    combined = json.loads((tmp_path / "combined" / "ablation_seeds.json").read_text())
    assert {g["config"] for g in combined["groups"]} == {"blind_ppm_open", "blind"}
    paired = combined["paired"]
    assert paired and all(len(p["differences"]) == 2 and p["reference"] == "blind" for p in paired), paired
    assert {p["metric"] for p in paired} >= {"TEPE", "EPE drop."}
    assert "Paired per seed" in done.stdout and "blind_ppm_open vs blind, TEPE:" in done.stdout
