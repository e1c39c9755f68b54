"""Two-process gloo DDP through torchrun: after training, both replicas hold identical weights.

``run_training`` all-gathers a bitwise digest of every parameter and buffer at the end of a
distributed run and fails if the ranks differ; rank 0 logs the shared digest, which must be the
digest of the weights it saved.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

from ppmstereo.checkpoint import load_checkpoint
from ppmstereo.training.distributed import parameter_digest

REPO = Path(__file__).resolve().parents[1]


def test_two_process_gloo_replicas_identical(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        str(REPO / "train.py"),
        "data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
        "data.synthetic.num_train=4", "model.train_iters=2", "train.batch_size=1",
        "train.steps=2", "train.save_every=1", "train.val_every=-1", "train.log_every=1",
        "train.device=cpu", "train.ddp_backend=gloo", f"run.dir={tmp_path}", "run.name=ddp",
    ]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-4000:]
    log = (tmp_path / "ddp" / "train.log").read_text()
    assert "on 2 process(es)" in log
    match = re.search(r"replicas identical on 2 ranks, weights sha1 ([0-9a-f]{40})", log)
    assert match, log[-2000:]

    from ppmstereo.networks import build_model
    from ppmstereo.config import config_from_dict

    payload = load_checkpoint(tmp_path / "ddp" / "checkpoints" / "last.pt")
    assert payload["step"] == 2 and payload["world_size"] == 2
    assert len(payload["rng_per_rank"]) == 2
    model = build_model(config_from_dict(payload["config"]).model)
    model.load_state_dict(payload["model"])
    assert parameter_digest(model) == match.group(1)
    first = load_checkpoint(tmp_path / "ddp" / "checkpoints" / "step_000001.pt")
    assert any(
        not (first["model"][k] == payload["model"][k]).all() for k in payload["model"]
    ), "the second step did not change the weights"
