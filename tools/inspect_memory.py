"""See the memory: which frames each query frame picked, and the attention mass it gave them.

    python tools/inspect_memory.py runs/synthetic_tiny/checkpoints/last.pt
    python tools/inspect_memory.py CHECKPOINT --split test --index 3 --frames 20 --out runs/inspect
    python tools/inspect_memory.py --init configs/train/synthetic.yaml --set model.memory.qk_init=tied
    python tools/inspect_memory.py CHECKPOINT --clips 0 1 2 3      # summary over 4 clips, map of the first
    python tools/inspect_memory.py CHECKPOINT --clips 0 1 2 3 --knockout   # EPE with the read-out off

One clip (default: the first of the checkpoint config's synthetic test split, cut to
``eval.kernel_size`` frames, i.e. one evaluation window) runs once through the model in eval mode
with ``eval.iters`` iterations and memory states that record the read-out diagnostics
(``ppmstereo.memory.stats``). ``--init CONFIG`` uses a freshly initialised model of that config
instead of a checkpoint (``--seed``), e.g. to measure the attention entropy at initialisation.

Writes ``<out>/memory_<clip>.png``: one heat map per scale (rows) and iteration (columns); in each,
x = query frame t, y = memory frame m, colour = the attention mass query t gave frame m
(probed exactly on ``--queries`` positions), dark grey = not picked. Frames flagged ``degraded``
or ``dropout`` (the probe's frames without stereo signal) are marked red on both axes.
``<out>/memory_<clip>.json`` holds the same numbers and the per-scale summary (alpha, entropy /
log #keys, read-out share, self mass, pick distance), which is also printed. On data with dropout
frames it adds, per scale and averaged over ``--clips``, how the memory treats them
(:func:`flagged_picks`: how often the other frames pick them against chance, the attention mass
they get, and their confidence u against the clean frames'). ``--knockout`` also predicts each clip
twice with the evaluation's windowed inference, read-out on and off
(``ppmstereo.memory.readout_knocked_out``: every alpha 0, the rest as trained), and reports the EPE
of the dropped, degraded and clean frames both ways (:func:`knockout`): how much the trained
network uses its memory. Drawn with OpenCV and numpy.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Optional, Sequence

import cv2
import numpy as np
import torch

CELL = 9  # pixels per matrix entry
GAP = 14
LABEL_H = 18
MARK = (40, 40, 230)  # BGR red: degraded frames
NOT_PICKED = (60, 60, 60)


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", nargs="?", type=Path, help="a checkpoint of ours (train.py, convert_checkpoint.py)")
    p.add_argument("--init", type=Path, default=None, metavar="CONFIG",
                   help="inspect a freshly initialised model of this config instead of a checkpoint")
    p.add_argument("--seed", type=int, default=0, help="--init: torch seed of the initialisation")
    p.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides (data for a checkpoint; anything for --init)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="which data list")
    p.add_argument("--clips", "--index", dest="clips", type=int, nargs="+", default=[0],
                   help="clip indices; the heat map shows the first, the summary averages all")
    p.add_argument("--frames", type=int, default=None, help="frames of the clip (default eval.kernel_size)")
    p.add_argument("--iters", type=int, default=None, help="iterations N (default eval.iters)")
    p.add_argument("--queries", type=int, default=256, help="probed query positions per frame")
    p.add_argument("--knockout", action="store_true",
                   help="also the EPE per frame kind with every read-out switched off (alpha = 0)")
    p.add_argument("--train-mode", action="store_true", help="run the model in training mode (as in training)")
    p.add_argument("--out", type=Path, default=None, help="output dir (default: next to the checkpoint, or runs/inspect)")
    return p.parse_args(argv)


def load(args: argparse.Namespace) -> tuple[torch.nn.Module, Any]:
    """The model and the config whose data and eval sections apply."""
    from omegaconf import OmegaConf

    from ppmstereo.model_loading import build_model_from_checkpoint
    from ppmstereo.config import load_config
    from ppmstereo.networks import build_model

    if (args.checkpoint is None) == (args.init is None):
        raise SystemExit("give a CHECKPOINT or --init CONFIG (not both)")
    if args.init is not None:
        cfg = load_config(str(args.init), args.overrides)
        torch.manual_seed(args.seed)
        return build_model(cfg.model).eval(), cfg
    model, cfg = build_model_from_checkpoint(args.checkpoint, "cpu")
    if args.overrides:
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(args.overrides)))
    return model, cfg


def run_clip(model: torch.nn.Module, sample: dict, iters: int, queries: int, train_mode: bool = False) -> list:
    """One padded forward pass with recording states; returns the per-scale final states."""
    from ppmstereo.evaluation.inference import InputPadder

    left, right = sample["left"], sample["right"]
    padder = InputPadder(left.shape, divis_by=32)
    lp, rp = padder.pad(left, right)
    t = left.shape[0]
    states = model.init_memory_states(1, t, lp.device, stats=True, stats_queries=queries)
    model.train(train_mode)
    with torch.no_grad():
        out = model(lp[None], rp[None], iters=iters, memory_states=states)
    return list(out.memory_states)


def mass_matrix(picked: np.ndarray, mass: np.ndarray, frames: int) -> np.ndarray:
    """(T memory frames, T queries) attention mass; NaN where frame m was not picked for query t."""
    mat = np.full((frames, frames), np.nan)
    for t in range(picked.shape[0]):
        for j, m in enumerate(picked[t]):
            if m >= 0:
                mat[m, t] = mass[t, j]
    return mat


def flagged_picks(record: dict, flags: np.ndarray) -> dict[str, float]:
    """How one scale's read-outs (a :func:`stats_record`) treat the flagged frames ``flags`` (T,).

    Over every read-out and every unflagged query frame t, its own frame excluded:
    ``pick_rate`` = the fraction of its filled slots that hold a flagged frame; ``chance`` = the
    fraction of flagged frames among the frames other than t (what picking at random gives);
    ``mass`` = the attention mass it gives flagged frames. ``u_flagged`` / ``u_clean``: mean
    confidence u of flagged / unflagged frames (when recorded). Empty without flagged frames.
    """
    flags = np.asarray(flags, bool)
    frames = len(flags)
    if not flags.any() or flags.all():
        return {}
    picks, hits, chance, mass = 0, 0, [], []
    for picked, weights in zip(record["picked"], record["mass"]):
        picked, weights = np.asarray(picked), np.asarray(weights)
        for t in np.flatnonzero(~flags):
            slots = (picked[t] >= 0) & (picked[t] != t)
            flagged = slots & flags[np.clip(picked[t], 0, frames - 1)]
            picks, hits = picks + int(slots.sum()), hits + int(flagged.sum())
            chance.append(flags.sum() / (frames - 1))
            mass.append(float(weights[t][flagged].sum()))
    out = {"pick_rate": hits / max(picks, 1), "chance": float(np.mean(chance)), "mass": float(np.mean(mass))}
    if "confidence" in record:
        u = np.asarray(record["confidence"])  # (read-outs, T)
        out.update(u_flagged=float(u[:, flags].mean()), u_clean=float(u[:, ~flags].mean()))
    return out


def draw_matrix(mat: np.ndarray, vmax: float, degraded: np.ndarray) -> np.ndarray:
    """BGR image of one (T, T) mass matrix, flagged frames (degraded, dropout) marked on both axes."""
    from ppmstereo.training.logging import colorize

    frames = mat.shape[0]
    rgb = colorize(torch.from_numpy(np.nan_to_num(mat, nan=0.0)).float(), 0.0, vmax).transpose(1, 2, 0)
    img = np.ascontiguousarray(rgb[..., ::-1])
    img[np.isnan(mat)] = NOT_PICKED
    img = cv2.resize(img, (frames * CELL, frames * CELL), interpolation=cv2.INTER_NEAREST)
    size = frames * CELL + 3
    canvas = np.full((size, size, 3), 255, np.uint8)
    canvas[3:, 3:] = img
    for f in np.flatnonzero(degraded):
        canvas[3 + f * CELL : 3 + (f + 1) * CELL, 0:2] = MARK  # memory frame (row)
        canvas[0:2, 3 + f * CELL : 3 + (f + 1) * CELL] = MARK  # query frame (column)
    return canvas


def render(records: dict[str, dict], degraded: np.ndarray, title: str) -> np.ndarray:
    """The whole figure: one row per scale, one heat map per iteration."""
    frames = len(degraded)
    mats = {name: [mass_matrix(np.array(p), np.array(m), frames) for p, m in zip(rec["picked"], rec["mass"])]
            for name, rec in records.items()}
    vmax = max([float(np.nanmax(x)) for ms in mats.values() for x in ms if np.isfinite(x).any()] or [1.0])
    tile = frames * CELL + 3
    cols = max(len(ms) for ms in mats.values())
    width = 70 + cols * (tile + GAP)
    height = 2 * LABEL_H + len(mats) * (tile + LABEL_H + GAP) + 30
    fig = np.full((height, width, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(fig, title, (6, 14), font, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    y = 2 * LABEL_H
    for name, ms in mats.items():
        rec = records[name]
        cv2.putText(fig, name, (6, y + tile // 2), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        for n, mat in enumerate(ms):
            x = 70 + n * (tile + GAP)
            fig[y + LABEL_H : y + LABEL_H + tile, x : x + tile] = draw_matrix(mat, vmax, degraded)
            label = f"n={n + 1} H={rec['entropy'][n]:.2f}"
            cv2.putText(fig, label, (x, y + LABEL_H - 5), font, 0.33, (0, 0, 0), 1, cv2.LINE_AA)
        y += tile + LABEL_H + GAP
    legend = (f"x: query frame t, y: memory frame m; colour: attention mass 0..{vmax:.2f}; "
              f"grey: not picked; red ticks: degraded or dropout frames")
    cv2.putText(fig, legend, (6, height - 10), font, 0.36, (0, 0, 0), 1, cv2.LINE_AA)
    return fig


def frame_kind_epe(pred: torch.Tensor, sample: dict) -> dict[str, float]:
    """EPE of ``pred`` (T, 1, H, W) on each of the clip's frame subsets (the evaluator's: dropped,
    degraded, clean) that has frames."""
    from ppmstereo.evaluation.scoring import frame_subsets
    from ppmstereo.evaluation.metrics import frame_subset_metrics

    out = {}
    for name, frames in frame_subsets(sample).items():
        out.update({name: v for k, v in frame_subset_metrics(pred, sample["disparity"], sample["valid"],
                                                             frames, name).items() if k == f"{name}_mean"})
    return out


def knockout(model: torch.nn.Module, sample: dict, ev: Any, iters: int) -> dict[str, float]:
    """``{kind: EPE, kind_off: EPE with every read-out off}`` for kind in dropout / degraded /
    clean (those the clip has), with the evaluation's windowed inference and windows ``ev`` at
    ``iters`` iterations (the script's ``--iters``, like its read-out statistics)."""
    from ppmstereo.evaluation.inference import windowed_inference
    from ppmstereo.memory import readout_knocked_out

    def predict() -> torch.Tensor:
        return windowed_inference(model, sample["left"], sample["right"], kernel_size=ev.kernel_size,
                                  stride=ev.stride, iters=iters, amp=ev.amp, windows=ev.windows)

    model.eval()
    on = frame_kind_epe(predict(), sample)
    with readout_knocked_out(model):
        off = frame_kind_epe(predict(), sample)
    return {**on, **{f"{k}_off": v for k, v in off.items()}}


def main(argv: Optional[Sequence[str]] = None) -> dict[str, Any]:
    from ppmstereo.data import build_dataset
    from ppmstereo.memory.stats import mean_summaries, stats_record, summarize_states
    from ppmstereo.model import SCALE_NAMES

    args = parse_args(argv)
    model, cfg = load(args)
    dataset = build_dataset(cfg.data, args.split)
    frames = args.frames or cfg.eval.kernel_size
    iters = args.iters or cfg.eval.iters
    summaries, dropout, knocked, first = [], [], [], None
    for index in args.clips:
        sample = dataset[index]
        sample = {k: (v[:frames] if isinstance(v, torch.Tensor) else v) for k, v in sample.items()}
        states = run_clip(model, sample, iters, args.queries, args.train_mode)
        summaries.append(summarize_states(states, SCALE_NAMES))
        if "dropout" in sample:
            flags = np.asarray(sample["dropout"], bool)
            dropout.append({name: flagged_picks(stats_record(s.stats), flags)
                            for name, s in zip(SCALE_NAMES, states) if s.stats})
        if args.knockout:
            knocked.append({"all": knockout(model, sample, cfg.eval, iters)})
        if first is None:
            first = (index, sample, states)
    index, sample, states = first
    records = {name: stats_record(s.stats) for name, s in zip(SCALE_NAMES, states) if s.stats}
    summary = mean_summaries(summaries)
    source = str(args.checkpoint) if args.checkpoint else f"init of {args.init} (seed {args.seed})"
    if args.out is not None:
        out_dir = args.out
    elif args.checkpoint is not None:
        ckpt = args.checkpoint
        out_dir = (ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent) / "inspect"
    else:
        out_dir = Path(cfg.run.dir) / "inspect"
    out_dir.mkdir(parents=True, exist_ok=True)
    name = (sample.get("meta") or {}).get("sequence", f"clip_{index}")
    none = torch.zeros(sample["left"].shape[0], dtype=torch.bool)
    degraded = np.asarray(sample.get("degraded", none), bool)
    dropped = np.asarray(sample.get("dropout", none), bool)
    report = {
        "source": source, "sequence": name, "split": args.split, "clips": list(args.clips),
        "frames": int(sample["left"].shape[0]), "iters": iters, "queries": args.queries,
        "policy": cfg.model.memory.policy, "degraded": degraded.tolist(), "dropout": dropped.tolist(),
        "summary": summary, "scales": records,
    }
    if dropout:
        report["dropout_picks"] = mean_summaries(dropout)
    if knocked:
        report["knockout"] = mean_summaries(knocked)["all"]  # mean over the clips
    (out_dir / f"memory_{name}.json").write_text(json.dumps(report, indent=1) + "\n")
    if records:
        title = f"{source} | {name} | {cfg.model.memory.policy}, K={cfg.model.memory.k}, N={iters}"
        cv2.imwrite(str(out_dir / f"memory_{name}.png"), render(records, degraded | dropped, title))
        print(f"wrote {out_dir / f'memory_{name}.png'} and {out_dir / f'memory_{name}.json'}")
    else:
        print(f"policy {cfg.model.memory.policy!r} has no read-out; wrote {out_dir / f'memory_{name}.json'}")
    keys = ("alpha", "entropy", "logit_std", "share", "self_mass", "pick_distance")
    print(f"{'scale':6} " + " ".join(f"{k:>13}" for k in keys) + f"   ({len(args.clips)} clip(s))")
    for scale, values in summary.items():
        print(f"{scale:6} " + " ".join(f"{values.get(k, float('nan')):13.5g}" for k in keys))
    if report.get("dropout_picks"):
        keys = ("pick_rate", "chance", "mass", "u_flagged", "u_clean")
        print(f"dropout frames, as the other frames read them:\n{'scale':6} " + " ".join(f"{k:>10}" for k in keys))
        for scale, values in report["dropout_picks"].items():
            print(f"{scale:6} " + " ".join(f"{values.get(k, float('nan')):10.4f}" for k in keys))
    if report.get("knockout"):
        ko = report["knockout"]
        print("EPE with the read-out on / off (every alpha 0), mean over the clips:")
        for kind in ("dropout", "degraded", "clean"):
            if kind in ko:
                print(f"  {kind:9} {ko[kind]:.4f} / {ko[kind + '_off']:.4f}")
    return report


if __name__ == "__main__":
    main()
