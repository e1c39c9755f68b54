"""tools/probe_memory_init.py: the init measurements behind the tiny preset's memory init."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SMALL = "data.synthetic.height=32,data.synthetic.width=64,train.batch_size=1"


def test_released_init_is_uniform_and_tied_gain_is_not(tmp_path):
    out = tmp_path / "probe.json"
    cmd = [
        sys.executable, str(ROOT / "tools/probe_memory_init.py"), "--batches", "2", "--json", str(out),
        "--variant", f"released:{SMALL}",
        "--variant", f"ours:{SMALL},model.memory.qk_init=tied,model.memory.qk_init_gain=10.0,model.memory.v_init=identity",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    report = json.loads(out.read_text())
    assert set(report) == {"released", "ours"}
    for scale in ("1/16", "1/8", "1/4"):
        released, ours = report["released"][scale], report["ours"][scale]
        assert released["entropy"] > 0.999  # uniform attention: the bootstrap problem of the released init
        assert ours["entropy"] < released["entropy"] - 0.05
        assert ours["logit_std"] > 10 * released["logit_std"]
        for r in (released, ours):
            assert 0.0 <= r["frac_negative"] <= 1.0 and r["dalpha_std"] >= 0.0
    assert "| released | 1/4 |" in res.stdout


def test_bad_variant_is_a_usage_error():
    res = subprocess.run([sys.executable, str(ROOT / "tools/probe_memory_init.py"), "--variant", "nokeys"],
                         capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 2 and "NAME:KEY=VALUE" in res.stderr
