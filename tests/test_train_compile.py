"""``train.compile=true`` through the real training loop: no graph break, no recompile per step.

Inductor is what a GPU run uses, but compiling even the tiny model with it takes many minutes
on a 2-core CPU (docs/benchmarks.md); ``aot_eager_decomp_partition`` traces the same forward and
backward graphs with Inductor's decompositions and runs them eagerly, so a graph break, a
recompile or a backward that cannot run shows here in about a minute.
"""

from pathlib import Path

import torch
import torch._dynamo
from torch._dynamo.utils import counters

from ppmstereo.config import load_config
from ppmstereo.training import run_training

CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "train" / "synthetic.yaml")


def test_compiled_training_has_one_graph_and_no_recompile(tmp_path, monkeypatch):
    torch._dynamo.reset()
    counters.clear()
    # Any recompile (a guard failing on step 2 or 3) raises instead of silently recompiling.
    monkeypatch.setattr(torch._dynamo.config, "error_on_recompile", True)
    cfg = load_config(CONFIG, [
        "data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
        "data.synthetic.num_train=4", "data.synthetic.num_val=1", "data.synthetic.eval_frames=2",
        "model.train_iters=2", "model.test_iters=2", "train.batch_size=1", "train.steps=3",
        "train.val_every=-1", "train.log_every=1", "train.image_every=100", "train.save_every=3",
        "train.compile=true", "train.compile_backend=aot_eager_decomp_partition",
        f"run.dir={tmp_path}", "run.name=c",
    ])
    try:
        run_training(cfg)
    finally:
        torch._dynamo.reset()
    assert sum(counters["graph_break"].values()) == 0, dict(counters["graph_break"])
    assert counters["stats"]["unique_graphs"] == 1
    assert (tmp_path / "c" / "checkpoints" / "last.pt").is_file()
