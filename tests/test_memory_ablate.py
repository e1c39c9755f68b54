"""scripts/ablate.py: config composition and the table format (no training here)."""

from pathlib import Path

import pytest

from _scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ablate():
    return load_script("scripts/ablate.py", "ablate_script")


def test_compose_merges_base_ablation_eval_and_overrides(ablate, tmp_path):
    cfg = ablate.compose_config(
        ROOT / "configs" / "ablation" / "k3.yaml",
        base=ROOT / "configs" / "train" / "synthetic.yaml",
        eval_config=ROOT / "configs" / "eval" / "synthetic_protocol.yaml",
        out_dir=tmp_path,
        steps=7,
        overrides=["train.batch_size=1", "model.memory.options.ppm.pool_size=2"],
    )
    assert cfg.model.memory.k == 3 and cfg.model.memory.options.ppm.pool_size == 2
    assert cfg.model.memory.qk_dim == 32  # from the tiny model preset under the training base
    assert cfg.train.steps == 7 and cfg.train.batch_size == 1
    assert cfg.run.name == "k3" and cfg.run.dir == str(tmp_path)
    assert cfg.data.test[0].split == "test" and cfg.eval.baselines is False
    # the memory ablations evaluate in the paper's windows (20, stride 10), by default too
    assert ablate.DEFAULT_EVAL.name == "synthetic_protocol.yaml"
    assert (cfg.eval.kernel_size, cfg.eval.stride) == (20, None)


def test_table_in_paper_format(ablate):
    rows = [{
        "name": "buffer_ppm",
        "metrics": {"disp_epe_bad_3px": 12.345, "disp_temp_epe_mean": 0.5, "disp_temp_epe_bad_1px": 7.0,
                    "disp_temp_epe_bad_3px": 1.25, "disp_epe_mean": 1.5},
        "params_m": 1.6423, "ms_per_frame": 41.2,
    }]
    table = ablate.format_table(rows, zero_tepe=0.25).splitlines()
    assert table[0] == "| config | δ3px | TEPE | δt1px | δt3px | EPE | params (M) | ms / frame |"
    assert table[2] == "| buffer_ppm | 12.35 | 0.500 | 7.00 | 1.25 | 1.500 | 1.642 | 41 |"
    assert table[3].startswith("| zero prediction | – | 0.250 |")
