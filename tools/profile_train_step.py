"""Where a training step of a recipe spends its time, part by part (docs/benchmarks.md).

    python tools/profile_train_step.py --steps 20            # the embedded default (python train.py)

Runs ``--steps`` real steps of the recipe's training loop pieces (the trainer ``train.py`` builds:
its loader, model, loss, AdamW, schedule) in this process, after ``--warmup`` steps, and times:
the loader (synthetic rendering, augmentation, collate), the forward's parts (feature encoder,
feature pyramid, context encoder, building the correlation pyramids, their lookups, the memory
read-outs, the rest of the update blocks: GRU, heads, convex upsampling), the loss, backward and
the optimizer step. Each part's time is its own (a part called inside another is subtracted from
it), wall clock with ``time.perf_counter`` around the calls: on a CPU every op is synchronous, so
the split is exact there; on a GPU it would measure launches, so the script refuses a GPU.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("loader", "feature encoder", "feature pyramid", "context encoder", "correlation build",
         "correlation lookup", "memory read-out", "update (rest)", "forward (rest)", "loss", "backward",
         "optimizer")


class PartTimer:
    """Exclusive wall time per part: a part entered inside another is not counted in the outer one."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {p: 0.0 for p in PARTS}
        self._stack: list[list[Any]] = []  # [part, start, time of the parts nested in it]

    @contextlib.contextmanager
    def part(self, name: str) -> Iterator[None]:
        self._stack.append([name, time.perf_counter(), 0.0])
        try:
            yield
        finally:
            name, start, inner = self._stack.pop()
            total = time.perf_counter() - start
            self.seconds[name] += total - inner
            if self._stack:
                self._stack[-1][2] += total

    def wrap(self, owner: Any, attr: str, name: str) -> None:
        """Time every call of ``owner.attr`` as part ``name``."""
        real = getattr(owner, attr)

        def timed(*args: Any, **kwargs: Any) -> Any:
            with self.part(name):
                return real(*args, **kwargs)

        setattr(owner, attr, timed)


def instrument(model: Any, timer: PartTimer) -> Callable[[], None]:
    """Route the model's parts through ``timer`` (instance attributes, and the correlation
    volumes' ``lookup``, made per step, on their classes); returns what undoes the class patch."""
    from ppmstereo.correlation import pyramid

    for attr, name in (("feature_encoder", "feature encoder"), ("feature_pyramid", "feature pyramid"),
                       ("context_encoder", "context encoder")):
        timer.wrap(getattr(model, attr), "forward", name)
    timer.wrap(model.correlation, "build", "correlation build")
    originals = {cls: cls.lookup for cls in (pyramid.RegCorrVolume, pyramid.AltCorrVolume)}
    for cls, real in originals.items():

        def lookup(self: Any, disp: Any, _real: Callable = real) -> Any:
            with timer.part("correlation lookup"):
                return _real(self, disp)

        cls.lookup = lookup
    for block in model.update_blocks:
        timer.wrap(block, "step", "update (rest)")
    for memory in model.memories:
        timer.wrap(memory, "forward", "memory read-out")

    def undo() -> None:
        for cls, real in originals.items():
            cls.lookup = real

    return undo


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "configs" / "train" / "synthetic.yaml"))
    p.add_argument("--steps", type=int, default=20, help="timed steps")
    p.add_argument("--warmup", type=int, default=3, help="untimed steps first")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="also write the table as JSON here")
    p.add_argument("overrides", nargs="*", help="config key=value overrides")
    return p.parse_args(argv)


def main(argv: Optional[list[str]] = None) -> dict[str, float]:
    import tempfile

    import torch

    from ppmstereo.config import load_config
    from ppmstereo.machine import machine_summary, matmul_rate
    from ppmstereo.training.distributed import DistInfo
    from ppmstereo.training.loop import build_trainer

    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = load_config(args.config, [*args.overrides, "train.device=cpu", "train.num_workers=0"])
    if cfg.train.accumulate_steps != 1:
        raise SystemExit("profile_train_step.py times one micro-batch a step (train.accumulate_steps=1)")
    with tempfile.TemporaryDirectory() as tmp:
        tr = build_trainer(cfg, DistInfo(), Path(tmp))
        timer = PartTimer()
        undo = instrument(tr.bare_model, timer)
        try:
            batches = iter(tr.loader)
            for step in range(args.warmup + args.steps):
                if step == args.warmup:
                    timer.seconds = {p: 0.0 for p in PARTS}
                    start = time.perf_counter()
                _timed_step(tr, cfg, batches, timer)
            wall = time.perf_counter() - start
        finally:
            undo()
    per_step = {p: 1e3 * s / args.steps for p, s in timer.seconds.items()}
    rate = matmul_rate()
    print(machine_summary(rate))
    print(f"{args.steps} steps of {args.config} {' '.join(args.overrides)}: {1e3 * wall / args.steps:.0f} ms a step")
    print("| part | ms / step | share |\n|---|---|---|")
    for part, ms in per_step.items():
        print(f"| {part} | {ms:.1f} | {100 * ms / (1e3 * wall / args.steps):.1f} % |")
    if args.json:
        args.json.write_text(json.dumps({"ms_per_step": per_step, "wall_ms": 1e3 * wall / args.steps,
                                         "matmul_gmacs": rate}, indent=2))
    return per_step


def _timed_step(tr: Any, cfg: Any, batches: Iterator[Any], timer: PartTimer) -> None:
    """One step as ``loop.train_step`` takes it (one micro-batch), each phase timed."""
    import torch

    from ppmstereo.training.loop import gradient_norm

    with timer.part("loader"):
        batch = next(batches)
    tr.model.train()
    tr.optimizer.zero_grad(set_to_none=True)
    with timer.part("forward (rest)"):
        out = tr.model(batch.left, batch.right, iters=cfg.model.train_iters)
    with timer.part("loss"):
        loss, _ = tr.loss_fn(list(out.predictions), list(out.confidences), batch.disparity, batch.valid)
    with timer.part("backward"):
        loss.backward()
    with timer.part("optimizer"):
        norm = gradient_norm(tr.model)  # as loop.train_step computes and clips it
        if cfg.train.clip_grad > 0:
            torch.nn.utils.clip_grads_with_norm_(tr.model.parameters(), cfg.train.clip_grad, norm)
        tr.optimizer.step()
        tr.scheduler.step()


if __name__ == "__main__":
    main()
