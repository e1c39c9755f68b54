"""Does the memory read-out get a learning signal at initialisation?

    python tools/probe_memory_init.py                      # the variants below, 8 batches each
    python tools/probe_memory_init.py --variant "mine:model.memory.qk_init=tied,model.memory.qk_init_gain=3"

The read-out gain starts at 0 (``F_agg = F_cost + α·softmax(q k'ᵀ/√D) v'``, α = 0 as in the
paper), so at the start only α receives a gradient, ``dL/dα = <dL/dF_agg, out>``, and it is
useful only if ``out`` carries something the GRU does not already have. For each initialisation
variant this builds the model of ``--config`` (same seed for every variant), runs training-mode
forwards and backwards on the first ``--batches`` training batches and prints, per scale:

* ``entropy``: attention entropy / log(#keys) of the read-out at init (1 = uniform: ``out`` is
  the per-channel mean of v, a constant the GRU's bias already provides);
* ``logit_std``: spread of the attention logits;
* ``dL/dα`` over the batches: mean, std, ``snr`` = |mean| / std (a consistent sign means a
  gradient step moves α the same way on most batches), and the fraction of batches with
  dL/dα < 0 (α grows under gradient descent).

Writes the same numbers as JSON with ``--json``. CPU, a few seconds per batch and variant.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ppmstereo.config import load_config  # noqa: E402
from ppmstereo.data import build_dataset, collate_stereo  # noqa: E402
from ppmstereo.losses import build_loss  # noqa: E402
from ppmstereo.memory.stats import summarize_states  # noqa: E402
from ppmstereo.model import SCALE_NAMES  # noqa: E402
from ppmstereo.networks import build_model

VARIANTS = {
    "default": [],
    "tied x3": ["model.memory.qk_init=tied", "model.memory.qk_init_gain=3.0"],
    "tied x5": ["model.memory.qk_init=tied", "model.memory.qk_init_gain=5.0"],
    "v identity": ["model.memory.v_init=identity"],
    "tied x3 + v identity": ["model.memory.qk_init=tied", "model.memory.qk_init_gain=3.0",
                             "model.memory.v_init=identity"],
    "tied x5 + v identity": ["model.memory.qk_init=tied", "model.memory.qk_init_gain=5.0",
                             "model.memory.v_init=identity"],
}
#: every variant sets all three keys, so a preset's own choice never leaks into "default"
BASE = ["model.memory.qk_init=default", "model.memory.qk_init_gain=1.0", "model.memory.v_init=default"]


def probe(config: str, overrides: list[str], batches: int, seed: int) -> dict[str, dict[str, float]]:
    """Per scale: entropy and logit std at init, and the statistics of dL/dα over ``batches``."""
    cfg = load_config(config, BASE + overrides)
    dataset = build_dataset(cfg.data, "train")
    loss_fn = build_loss(cfg.loss)
    torch.manual_seed(seed)
    model = build_model(cfg.model).train()
    bs = cfg.train.batch_size
    grads, summaries = [], []
    for i in range(batches):
        batch = collate_stereo([dataset[i * bs + j] for j in range(bs)])
        states = model.init_memory_states(batch.batch_size, batch.num_frames, batch.left.device, stats=True)
        model.zero_grad(set_to_none=True)
        out = model(batch.left, batch.right, memory_states=states)
        loss, _ = loss_fn(out.predictions, out.confidences, batch.disparity, batch.valid)
        loss.backward()
        grads.append([float(m.alpha.grad) for m in model.memories])
        summaries.append(summarize_states(out.memory_states, SCALE_NAMES))
    g = torch.tensor(grads, dtype=torch.float64)  # (batches, scales)
    result = {}
    for s, name in enumerate(SCALE_NAMES):
        mean, std = float(g[:, s].mean()), float(g[:, s].std()) if batches > 1 else 0.0
        result[name] = {
            "entropy": sum(x[name]["entropy"] for x in summaries) / batches,
            "logit_std": sum(x[name]["logit_std"] for x in summaries) / batches,
            "dalpha_mean": mean,
            "dalpha_std": std,
            "snr": abs(mean) / std if std > 0 else float("inf"),
            "frac_negative": float((g[:, s] < 0).double().mean()),
        }
    return result


def _variant(text: str) -> tuple[str, list[str]]:
    name, _, keys = text.partition(":")
    if not keys:
        raise argparse.ArgumentTypeError(f"--variant wants NAME:KEY=VALUE[,KEY=VALUE...], got {text!r}")
    return name, keys.split(",")


def main(argv: Any = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "configs/train/synthetic.yaml"))
    p.add_argument("--batches", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variant", type=_variant, action="append", help="NAME:KEY=VALUE,... (repeatable)")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if args.batches < 1:
        p.error(f"--batches must be >= 1, got {args.batches}")
    variants = dict(args.variant) if args.variant else VARIANTS
    report = {}
    print("| init | scale | entropy | logit std | dL/dα mean | dL/dα std | snr | frac dL/dα<0 |")
    print("|---|---|---|---|---|---|---|---|")
    for name, overrides in variants.items():
        report[name] = probe(args.config, overrides, args.batches, args.seed)
        for scale, r in report[name].items():
            print(f"| {name} | {scale} | {r['entropy']:.4f} | {r['logit_std']:.3f} | {r['dalpha_mean']:+.3e} "
                  f"| {r['dalpha_std']:.3e} | {r['snr']:.2f} | {r['frac_negative']:.2f} |", flush=True)
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
