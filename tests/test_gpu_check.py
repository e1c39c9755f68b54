"""tools/gpu_check.py rehearsed on the CPU at tiny sizes: every step runs, the JSON is written as
it goes and keeps what ran when a later step fails."""

import json

from _scripts import load_script

gpu_check = load_script("tools/gpu_check.py", "gpu_check")
TINY = ["--device", "cpu", "--preset", "ppmstereo_tiny", "--height", "64", "--width", "128", "--frames", "3",
        "--batches", "1", "--window", "4", "--val-height", "64", "--val-width", "128", "--val-iters", "2"]


def test_every_step_runs_on_a_cpu(tmp_path):
    out = tmp_path / "check.json"
    assert gpu_check.main([*TINY, "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["machine"]["device"] == "cpu" and data["machine"]["gpus_visible"] == 0
    from ppmstereo.memory import policy_entries

    # every registered policy with a read-out (the built-ins, and any another test registered)
    assert set(data["sdpa"]) == {entry.name for entry in policy_entries() if entry.load() is not None}
    assert {"full", "memflow", "latest", "random", "xmem", "rmem", "ppm"} <= set(data["sdpa"])
    step = data["train_step"]["batch_1"]
    assert step["peak_mib"] > 0 and step["step_s"] > 0 and step["projected_days"] > 0
    val = data["validation_window"]
    assert val["none"]["seconds"] > 0 and val["bf16"]["seconds"] > 0 and 0 <= val["max_abs_diff_px"] < 50
    assert "skipped" in data["all_reduce"]


def test_a_failing_step_is_recorded_and_the_rest_still_run(tmp_path, monkeypatch):
    def boom(args, device):
        raise RuntimeError("CUDA out of memory (pretend)")

    steps = tuple((n, boom if n == "sdpa" else f) for n, f in gpu_check.STEPS)
    monkeypatch.setattr(gpu_check, "STEPS", steps)
    monkeypatch.setattr(gpu_check, "_RESULT", {})
    out = tmp_path / "check.json"
    assert gpu_check.main([*TINY, "--only", "machine", "sdpa", "all_reduce", "--out", str(out)]) == 1
    data = json.loads(out.read_text())
    assert data["sdpa"]["error"].startswith("RuntimeError: CUDA out of memory")
    assert data["machine"]["device"] == "cpu" and "skipped" in data["all_reduce"]
