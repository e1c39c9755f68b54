"""``train.py --dry-run``: what a recipe will read and cost, before a GPU is booked.

Prints the clips each training dataset contributes (after its ``repeat``) and its share of the
mixture, the global batch, the clips seen over the run (and how many passes over the mixture that
is), and a projected wall time at the paper's pace. The pace: the paper trains 180k steps in about
4.5 days on 8 A100s at 2 clips of 5 frames at 320x512 per GPU, i.e. a fixed time per frame-pixel
per GPU-iteration; the projection scales that by this recipe's frames x pixels per GPU per step
and its ``model.train_iters`` / 10. It is a scaling, not a measurement: the architecture, the
precision and the card change the real pace (``scripts/gpu_check.py`` measures a step).
"""

from __future__ import annotations

from dataclasses import dataclass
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

    @property
    def total_clips(self) -> int:
        return sum(n for _, n in self.parts)

    @property
    def clips_seen(self) -> int:
        return self.steps * self.global_batch


def _describe(spec: Any) -> str:
    text = f"{spec.name} {spec.split}"
    if spec.name in ("sceneflow", "sintel"):
        text += f" [{', '.join(spec.passes)}]"
    if spec.windows != "first":
        text += f" windows={spec.windows}"
    return text + (f" x{spec.repeat}" if spec.repeat != 1 else "")


def seconds_at_paper_pace(cfg: Any) -> float:
    """Projected wall time of ``cfg.train.steps`` steps (see the module docstring)."""
    paper_unit = PAPER_SECONDS / (PAPER_STEPS * PAPER_BATCH * PAPER_FRAMES * PAPER_PIXELS * PAPER_ITERS)
    height, width = cfg.data.augment.crop_size if cfg.data.augment.enabled else (cfg.data.synthetic.height,
                                                                              cfg.data.synthetic.width)
    frames = max(spec.sample_len for spec in cfg.data.train)
    per_gpu = cfg.train.batch_size * frames * height * width * cfg.model.train_iters
    return cfg.train.steps * per_gpu * paper_unit  # data parallel: a step's time is one GPU's share


def plan_recipe(cfg: Any, gpus: int) -> RecipePlan:
    """Build every training dataset of ``cfg`` (they must exist) and size the run on ``gpus`` GPUs."""
    from ppmstereo.data import build_spec_dataset

    parts = [(_describe(spec), len(build_spec_dataset(cfg.data, "train", spec))) for spec in cfg.data.train]
    return RecipePlan(parts=parts, gpus=gpus, global_batch=cfg.train.batch_size * gpus, steps=cfg.train.steps,
                      seconds=seconds_at_paper_pace(cfg))


def print_plan(plan: RecipePlan, echo: Callable[[str], None] = print) -> None:
    total = plan.total_clips
    echo("training data (clips after repeat, share of the mixture):")
    for name, n in plan.parts:
        echo(f"  {name:<48s} {n:>10,d}  {100 * n / total:5.1f} %")
    echo(f"  {'total':<48s} {total:>10,d}")
    echo(f"global batch   {plan.global_batch} = {plan.gpus} GPUs x {plan.global_batch // plan.gpus} clips")
    echo(f"clips seen     {plan.clips_seen:,d} over {plan.steps:,d} steps "
         f"({plan.clips_seen / total:.2f} passes over the mixture)")
    echo(f"wall time      {plan.seconds / 86400:.1f} days ({plan.seconds / 3600:.1f} h) projected at the paper's pace "
         f"(180k steps of 8 x 2 clips, 5 x 320x512, N = 10, in 4.5 days on 8 A100s)")


__all__ = ["RecipePlan", "plan_recipe", "print_plan", "seconds_at_paper_pace"]
