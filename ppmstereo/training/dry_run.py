"""``train.py --dry-run``: what a recipe will read and cost, before a GPU is booked.

Prints the clips each training dataset contributes (after its ``repeat``) and its share of the
mixture, the global batch, the clips seen over the run (and how many passes over the mixture that
is), and a projected wall time at the paper's pace. It also refuses what the job would die of
later (:func:`check_launch`): a frozen part without weights, a missing validation set, a resume
that would be refused; and says where the run directory is and whether the run starts fresh or
resumes. The pace: the paper trains 180k steps in about
4.5 days on 8 A100s at 2 clips of 5 frames at 320x512 per GPU, i.e. a fixed time per frame-pixel
per GPU-iteration; the projection scales that by this recipe's frames x pixels per GPU per step
and its ``model.train_iters`` / 10. It is a scaling, not a measurement: the architecture, the
precision and the card change the real pace (``tools/gpu_check.py`` measures a step).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

PAPER_SECONDS = 4.5 * 86400  # 180k steps "about 4.5 days" on 8 A100s (paper §4.1)
PAPER_STEPS, PAPER_GPUS, PAPER_BATCH, PAPER_FRAMES, PAPER_ITERS = 180_000, 8, 2, 5, 10
PAPER_PIXELS = 320 * 512


@dataclass
class RecipePlan:
    """The numbers ``--dry-run`` prints."""

    parts: list[tuple[str, int]]  # (dataset description, clips after repeat)
    gpus: int
    global_batch: int
    steps: int
    seconds: float  # projected wall time
    accumulate: int = 1  # micro-batches per step (train.accumulate_steps)

    @property
    def total_clips(self) -> int:
        return sum(n for _, n in self.parts)

    @property
    def clips_seen(self) -> int:
        return self.steps * self.global_batch


def _describe(spec: Any) -> str:
    from ppmstereo.spec.builtins import spec_options
    from ppmstereo.spec.catalog import lookup

    text = f"{spec.name} {spec.split}"
    if "passes" in spec_options(lookup("dataset", spec.name)):
        text += f" [{', '.join(spec.passes)}]"
    if spec.windows != "first":
        text += f" windows={spec.windows}"
    return text + (f" x{spec.repeat}" if spec.repeat != 1 else "")


def seconds_at_paper_pace(cfg: Any) -> float:
    """Projected wall time of ``cfg.train.steps`` steps (see the module docstring)."""
    paper_unit = PAPER_SECONDS / (PAPER_STEPS * PAPER_BATCH * PAPER_FRAMES * PAPER_PIXELS * PAPER_ITERS)
    height, width = _clip_size(cfg)
    frames = _clip_frames(cfg)
    per_gpu = cfg.train.batch_size * cfg.train.accumulate_steps * frames * height * width * cfg.model.train_iters
    return cfg.train.steps * per_gpu * paper_unit  # data parallel: a step's time is one GPU's share


def plan_recipe(cfg: Any, gpus: int) -> RecipePlan:
    """Build every training dataset of ``cfg`` (they must exist) and size the run on ``gpus`` GPUs."""
    from ppmstereo.data import build_spec_dataset

    parts = [(_describe(spec), len(build_spec_dataset(cfg.data, "train", spec))) for spec in cfg.data.train]
    from ppmstereo.training.resume_check import global_batch

    return RecipePlan(parts=parts, gpus=gpus, global_batch=global_batch(cfg, gpus),
                      steps=cfg.train.steps, seconds=seconds_at_paper_pace(cfg), accumulate=cfg.train.accumulate_steps)


def check_launch(cfg: Any, gpus: int) -> list[str]:
    """What the job would die of after start-up, checked now; the lines to print.

    - the run directory: resumes ``last.pt`` (from which step; a resume the config check would
      refuse raises :class:`~ppmstereo.training.resume_check.ResumeMismatch` here), fine-tunes
      from ``train.init_weights`` (the file must exist), or starts fresh, in which case every
      frozen part needs its weights (the model is built on the meta device to ask it);
    - the validation set is built (a missing split would fail at the first validation).

    Raises:
        UserError (or FileNotFoundError, naming the path) for each of these.
    """
    from ppmstereo.errors import UserError
    from ppmstereo.training.resume_check import check_last_checkpoint

    run_dir = Path(cfg.run.dir) / cfg.run.name
    found = check_last_checkpoint(cfg, run_dir, gpus)  # raises the refusal training would
    if found is not None:
        step, changes = found
        start = f"resumes checkpoints/last.pt at step {step}"
        if changes.allowed or changes.refused:
            start += f" (changed: {changes.describe()})"
    elif cfg.train.init_weights:
        if not Path(cfg.train.init_weights).is_file():
            raise UserError(f"train.init_weights: file not found: {cfg.train.init_weights}")
        start = f"starts fresh from train.init_weights={cfg.train.init_weights}"
    else:
        _check_frozen_parts(cfg)
        start = "starts fresh"
    lines = [f"run directory  {run_dir.resolve()}: {start}"]
    return lines + _check_validation(cfg)


def estimate_step_memory(cfg: Any, gpus: int) -> str:
    """``--dry-run --estimate-memory``: one training step's peak memory on one GPU, traced on fake
    tensors (:func:`~ppmstereo.training.memory_estimate.estimate_training_step`; minutes at the
    paper's size). A micro-batch of ``train.batch_size`` clips at the crop size and the clip
    length, in ``train.amp`` (fp16 sized as bf16), with ``train.activation_checkpointing``."""
    from ppmstereo.training.memory_estimate import estimate_training_step

    height, width = _clip_size(cfg)
    frames = _clip_frames(cfg)
    amp = "none" if cfg.train.amp == "none" else "bf16"
    est = estimate_training_step(cfg, height, width, frames, cfg.train.batch_size, amp, ddp=gpus > 1)
    checkpointing = "on" if cfg.train.activation_checkpointing else "off"
    return (f"step memory    {est.total_mib:,.0f} MiB per GPU, estimated on fake tensors ({cfg.train.batch_size} x "
            f"{frames} x {height}x{width}, {amp}, activation checkpointing {checkpointing}; docs/benchmarks.md)")


def _clip_frames(cfg: Any) -> int:
    """The longest training clip (the synthetic generator's ``num_frames``; ``sample_len`` else)."""
    return max(cfg.data.synthetic.num_frames if spec.name == "synthetic" else spec.sample_len
               for spec in cfg.data.train)


def _clip_size(cfg: Any) -> tuple[int, int]:
    """The training crop (or the synthetic frame size without augmentation)."""
    if cfg.data.augment.enabled:
        return tuple(cfg.data.augment.crop_size)
    return cfg.data.synthetic.height, cfg.data.synthetic.width


def _check_frozen_parts(cfg: Any) -> None:
    """Build the model on the meta device (no memory, no compute) and ask its frozen parts."""
    import torch

    from ppmstereo.networks import build_model
    from ppmstereo.training.loop import check_frozen_weights

    with torch.device("meta"):
        model = build_model(cfg.model)
    check_frozen_weights(model)


def _check_validation(cfg: Any) -> list[str]:
    from ppmstereo.data import build_dataset
    from ppmstereo.training.validation import validation_count

    if cfg.train.val_every < 0 or not cfg.data.val:
        return ["validation     none (train.val_every=-1 or no data.val)"]
    sequences = len(build_dataset(cfg.data, "val"))
    used = validation_count(sequences, cfg.train.val_max_sequences)
    every = f"every {cfg.train.val_every} steps and " if cfg.train.val_every > 0 else ""
    names = ", ".join(_describe(spec) for spec in cfg.data.val)
    return [f"validation     {names}: {used} of {sequences} sequences, {every}at the end"]


def print_plan(plan: RecipePlan, echo: Callable[[str], None] = print) -> None:
    total = plan.total_clips
    echo("training data (clips after repeat, share of the mixture):")
    for name, n in plan.parts:
        echo(f"  {name:<48s} {n:>10,d}  {100 * n / total:5.1f} %")
    echo(f"  {'total':<48s} {total:>10,d}")
    per_gpu = plan.global_batch // plan.gpus
    split = f" (micro-batches of {per_gpu // plan.accumulate} x {plan.accumulate})" if plan.accumulate > 1 else ""
    echo(f"global batch   {plan.global_batch} = {plan.gpus} GPUs x {per_gpu} clips{split}")
    echo(f"clips seen     {plan.clips_seen:,d} over {plan.steps:,d} steps "
         f"({plan.clips_seen / total:.2f} passes over the mixture)")
    echo(f"wall time      {plan.seconds / 86400:.1f} days ({plan.seconds / 3600:.1f} h) projected at the paper's pace "
         f"(180k steps of 8 x 2 clips, 5 x 320x512, N = 10, in 4.5 days on 8 A100s)")


__all__ = ["RecipePlan", "check_launch", "estimate_step_memory", "plan_recipe", "print_plan", "seconds_at_paper_pace"]
