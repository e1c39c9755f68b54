"""The training loop: build, train_step, train_one_epoch, run_training.

Beside it in ``training/``: validation (``validation.py``), what a step logs (``step_log.py``),
seeds and deterministic kernels (``determinism.py``), the seeded dataset wrapper
(``seeded_dataset.py``), checkpoints, the stop signals and the resume check.

Exact resume: the data order is a function of ``(seed, epoch)`` only
(:class:`~ppmstereo.training.distributed.ResumableShardSampler`), every sample's random
augmentation is seeded from ``(seed, epoch, index)`` (:class:`SeededDataset`), the loader has its
own generator so building an iterator mid-epoch does not move the global RNG, and a checkpoint
stores the data position and every RNG state. On CPU, where :func:`configure_determinism` always
turns on PyTorch's deterministic algorithms, a run killed and resumed therefore ends with the same
weights, bit for bit, as an uninterrupted one, at any thread count.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from pathlib import Path
from typing import Any, Optional, Sequence

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn
from torch.utils.data import DataLoader

from ppmstereo.checkpoint import load_checkpoint, load_pretrained
from ppmstereo.data.faults import TooManyBadSamples
from ppmstereo.errors import UserError
from ppmstereo.run_status import read_status, write_status
from ppmstereo.runtime import autocast, computes_on_cpu, flush_denormals, set_tf32
from ppmstereo.training.alpha_signs import count_alpha_signs
from ppmstereo.training.averaging import restore_average, start_average
from ppmstereo.training.checkpoint import TrainState, restore_training_state, save_training_checkpoint
from ppmstereo.training.distributed import (
    DistInfo,
    ResumableShardSampler,
    any_true,
    barrier,
    check_replicas_in_sync,
    check_shared_dir,
    cleanup_distributed,
    init_distributed,
    main_process_first,
    wrap_ddp,
)
from ppmstereo.training.logging import RunLogger
from ppmstereo.training.optim import (
    build_grad_scaler,
    build_optimizer,
    build_scheduler,
)
from ppmstereo.training.resume_check import refuse_other_experiment
from ppmstereo.training.determinism import configure_determinism, restore_determinism, seed_everything
from ppmstereo.training.seeded_dataset import SeededDataset
from ppmstereo.training.signals import StopRequest, TrainingStopped
from ppmstereo.training.trainer import Trainer
from ppmstereo.training.step_log import is_log_step, log_images, log_memory, log_step, stats_states
from ppmstereo.training.validation import run_validation, validation_due


class TrainingDiverged(UserError):
    """Too many skipped non-finite steps (loss or gradient norm) in a row."""


def prepare_run_dir(cfg: DictConfig, command: Optional[Sequence[str]], info: DistInfo) -> Path:
    """Create ``<run.dir>/<run.name>`` and write the paper trail (rank 0).

    ``config.yaml`` holds the resolved config of the latest invocation; ``command.txt`` gets one
    line per invocation, so resumes are visible.
    """
    run_dir = Path(cfg.run.dir) / cfg.run.name
    if info.is_main:
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        for stale in (run_dir / "checkpoints").glob(".*.tmp"):  # left by a save that was killed
            stale.unlink(missing_ok=True)
        (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
        line = " ".join(command) if command is not None else "<run_training called from Python>"
        if info.enabled:
            line += f"  # torchrun, world size {info.world_size}"
        with open(run_dir / "command.txt", "a") as handle:
            handle.write(line + "\n")
    barrier(info)
    return run_dir


def build_train_loader(
    cfg: DictConfig, info: DistInfo
) -> tuple[SeededDataset, ResumableShardSampler, DataLoader]:
    """Training dataset, this rank's sampler and the loader (per-process ``train.batch_size``)."""
    from ppmstereo.data import build_dataset, collate_stereo
    from ppmstereo.data.workers import loader_context, loader_worker_init

    with main_process_first(info):  # rank 0 checks the files and caches what it found (dr_index.py)
        parts = build_dataset(cfg.data, "train")
    dataset = SeededDataset(parts, seed=cfg.train.seed, on_error=cfg.data.on_error)
    accumulate = cfg.train.accumulate_steps
    if accumulate < 1:
        raise UserError(f"train.accumulate_steps must be >= 1, got {accumulate}")
    sampler = ResumableShardSampler(
        len(dataset), rank=info.rank, world_size=info.world_size, seed=cfg.train.seed,
        accumulate=accumulate, batch_size=cfg.train.batch_size,
    )
    if sampler.steps_per_epoch < 1:
        raise UserError(
            f"training set has {len(dataset)} clips, fewer than one step's batch_size {cfg.train.batch_size} "
            f"x {info.world_size} process(es) x accumulate_steps {accumulate}"
        )
    loader = DataLoader(
        dataset,
        batch_size=cfg.train.batch_size,
        sampler=sampler,
        num_workers=cfg.train.num_workers,
        collate_fn=collate_stereo,
        drop_last=True,
        pin_memory=info.device.type == "cuda",
        # OpenCV on one thread per worker; workers forked and deaf to the stop signals
        worker_init_fn=loader_worker_init(cfg.train.stop_signals, OmegaConf.to_container(cfg.imports, resolve=True)),
        multiprocessing_context=loader_context(cfg.train.num_workers),
        # Own generator: creating an iterator must not draw from the global torch RNG.
        generator=torch.Generator().manual_seed(cfg.train.seed),
    )
    return dataset, sampler, loader


def build_trainer(cfg: DictConfig, info: DistInfo, run_dir: Path) -> Trainer:
    """Model, loss, optimizer, schedule, scaler, data and logger for this process."""
    from ppmstereo.losses import build_loss
    from ppmstereo.networks import build_model

    set_tf32(info.device, cfg.train.tf32)
    model = build_model(cfg.model).to(info.device)
    model.activation_checkpointing = cfg.train.activation_checkpointing
    optimizer = build_optimizer(model, cfg.train.lr, cfg.train.weight_decay, cfg.train.eps)
    scheduler = build_scheduler(optimizer, cfg.train.lr, cfg.train.steps, cfg.train.pct_start)
    dataset, sampler, loader = build_train_loader(cfg, info)
    # DDP first, then compile, as PyTorch recommends: dynamo then splits the graph at DDP's bucket
    # boundaries so the gradient all-reduce overlaps the backward.
    wrapped: nn.Module = wrap_ddp(model, info, cfg.train.find_unused_parameters)
    if cfg.train.compile and cfg.train.accumulate_steps > 1 and info.enabled:
        raise UserError(
            "train.compile=true with train.accumulate_steps > 1 on several processes is refused: the "
            "micro-batches rely on DDP's no_sync, which is not tested through torch.compile here; "
            "set train.compile=false, or train.accumulate_steps=1"
        )
    if cfg.train.compile:
        wrapped = torch.compile(wrapped, backend=cfg.train.compile_backend)
    logger = RunLogger(run_dir, info.is_main, cfg.train.steps)
    return Trainer(
        cfg=cfg, info=info, run_dir=run_dir, model=wrapped, loss_fn=build_loss(cfg.loss),
        optimizer=optimizer, scheduler=scheduler,
        scaler=build_grad_scaler(cfg.train.amp, info.device),
        dataset=dataset, sampler=sampler, loader=loader, logger=logger,
    )


def restore_or_init(tr: Trainer) -> TrainState:
    """Resume from ``checkpoints/last.pt`` if it exists, else apply ``train.init_weights``."""
    last = tr.checkpoint_dir / "last.pt"
    if last.is_file():
        payload = load_checkpoint(last, map_location="cpu")
        state = restore_training_state(tr, payload, last)
        tr.average = restore_average(tr, payload, last)
        return state
    if not tr.cfg.train.init_weights:
        check_frozen_weights(tr.bare_model)  # (a checkpoint in init_weights fills every frozen part)
        tr.average = start_average(tr)
        return TrainState()
    report = load_pretrained(
        tr.bare_model, tr.cfg.train.init_weights,
        allow_missing=tr.cfg.train.allow_missing_keys,
        allow_unexpected=tr.cfg.train.allow_unexpected_keys,
    )
    tr.logger.info(
        f"initialised weights from {tr.cfg.train.init_weights}: "
        f"{len(report['missing'])} missing keys {report['missing'][:10]}, "
        f"{len(report['unexpected'])} unexpected keys {report['unexpected'][:10]}"
    )
    tr.average = start_average(tr)
    return TrainState()


def check_frozen_weights(model: nn.Module) -> None:
    """Refuse to train a model part that is frozen but was never given weights: any module with a
    ``frozen_weights_missing()`` method that returns a message (e.g. the ConvNeXt context)."""
    problems = [f"{name or 'model'}: {msg}" for name, m in model.named_modules()
                if callable(getattr(m, "frozen_weights_missing", None)) and (msg := m.frozen_weights_missing())]
    if problems:
        raise UserError("; ".join(problems))


def train_step(tr: Trainer, batches: Any, memory_stats: bool = False) -> tuple[dict[str, Any], Optional[str], Any]:
    """One optimizer step over ``train.accumulate_steps`` micro-batches (a list; one batch alone
    is taken as a list of one).

    Each micro-batch's loss is scaled by 1/A and back-propagated, the gradients adding up; under
    DDP the all-reduce runs on the last micro-batch only (``no_sync`` on the others), so the step
    sees the gradient that ``world_size * A`` ranks without accumulation would (the loss is a
    masked mean per micro-batch; DDP averages over ranks).

    The step is skipped, on every rank together, when a micro-batch's loss is not finite on any
    rank (one all-reduce) or when the total gradient norm is not finite. The norm is computed
    every step (also with ``train.clip_grad=0``) after the all-reduce, so it is the same number
    on every rank and the ranks agree without a collective. Under fp16 the grad scaler skips a
    step whose unscaled gradient overflowed and lowers its scale: that is its own skip (``"amp"``),
    not a non-finite gradient.

    Args:
        memory_stats: also record the memory's read-out diagnostics in
            ``out.memory_states`` (logging steps only, last micro-batch; other steps compute none).

    Returns:
        The loss metrics (the micro-batches' mean, plus ``grad_norm`` when the loss was finite),
        why the step was skipped (None: applied; ``"loss"``, ``"gradient"`` or ``"amp"``), and the
        last micro-batch's model output (for image logging).
    """
    batches = list(batches) if isinstance(batches, (list, tuple)) else [batches]
    info = tr.info
    tr.model.train()
    tr.optimizer.zero_grad(set_to_none=True)
    sums: dict[str, Any] = {}
    finite = True
    for m, batch in enumerate(batches):
        last = m == len(batches) - 1
        with _gradient_sync(tr.model, enabled=last):
            loss, metrics, out = _micro_step(tr, batch, memory_stats and last, scale=1.0 / len(batches))
        finite = finite and bool(torch.isfinite(loss))
        for key, value in metrics.items():
            sums[key] = sums[key] + value if key in sums else value
    metrics = {k: v / len(batches) for k, v in sums.items()} if len(batches) > 1 else sums
    if any_true(not finite, info):
        tr.optimizer.zero_grad(set_to_none=True)
        return metrics, "loss", out
    if tr.scaler is not None:
        tr.scaler.unscale_(tr.optimizer)
    norm = gradient_norm(tr.model)
    norm_finite = bool(torch.isfinite(norm))
    if not norm_finite and tr.scaler is None:
        tr.optimizer.zero_grad(set_to_none=True)
        return metrics, "gradient", out
    if norm_finite:
        metrics["grad_norm"] = norm
        if tr.cfg.train.clip_grad > 0:
            nn.utils.clip_grads_with_norm_(tr.model.parameters(), tr.cfg.train.clip_grad, norm)
    if tr.scaler is not None:  # after an inf found by unscale_, step() skips and update() lowers the scale
        tr.scaler.step(tr.optimizer)
        tr.scaler.update()
    else:
        tr.optimizer.step()
    return metrics, None if norm_finite else "amp", out


def gradient_norm(model: nn.Module) -> torch.Tensor:
    """The total 2-norm of every parameter's gradient (0-dim tensor; 0 if none has one).

    ``clip_grad_norm_`` is exactly this norm followed by ``clip_grads_with_norm_``, so clipping
    with it changes nothing in the update.
    """
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    if not grads:
        return torch.zeros(())
    return nn.utils.get_total_norm(grads, norm_type=2.0)


def _micro_step(tr: Trainer, batch: Any, memory_stats: bool, scale: float) -> tuple[torch.Tensor, dict, Any]:
    """Forward and backward of one micro-batch, its loss scaled by ``scale``; (loss, metrics, out)."""
    cfg, info = tr.cfg, tr.info
    batch = batch.to(info.device, non_blocking=True)  # pinned on CUDA: the copy overlaps
    kwargs = {}
    if memory_stats:
        kwargs["memory_states"] = stats_states(tr.bare_model, batch.batch_size, batch.num_frames, info.device)
    with autocast(info.device, cfg.train.amp, option="train.amp"):
        out = tr.model(batch.left, batch.right, iters=cfg.model.train_iters, **kwargs)
    # The loss runs in fp32 whatever the autocast dtype.
    loss, metrics = tr.loss_fn(
        [p.float() for p in out.predictions], [c.float() for c in out.confidences],
        batch.disparity, batch.valid,
    )
    scaled = loss * scale if scale != 1.0 else loss
    if tr.scaler is not None:
        scaled = tr.scaler.scale(scaled)
    # a non-finite loss is back-propagated too (its gradients are dropped): every rank runs the
    # same backward passes, so DDP's all-reduce stays in step without a collective per micro-batch
    scaled.backward()
    return loss, metrics, out


def _gradient_sync(model: nn.Module, enabled: bool) -> Any:
    """DDP's ``no_sync`` unless ``enabled`` (the last micro-batch); a no-op without DDP."""
    no_sync = getattr(model, "no_sync", None)
    if enabled or no_sync is None:
        return contextlib.nullcontext()
    return no_sync()


def train_one_epoch(tr: Trainer, state: TrainState) -> None:
    """Train from ``state``'s data position to the end of the epoch or ``train.steps``."""
    cfg = tr.cfg.train
    tr.dataset.set_epoch(state.epoch)
    tr.sampler.set_epoch(state.epoch, start=state.index * cfg.batch_size * cfg.accumulate_steps)
    tick = time.perf_counter()
    for batches in _steps(tr.loader, cfg.accumulate_steps):
        tr.meter["lr"] = tr.optimizer.param_groups[0]["lr"]  # the lr this step used
        stats_step = is_log_step(tr, state.step + 1)
        for batch in batches:
            _count_replaced(tr, state, batch)
        metrics, skipped, out = train_step(tr, batches, memory_stats=stats_step)
        applied = skipped is None
        batch = batches[-1]
        if applied:  # gradients of this step are still there (all-reduced under DDP)
            count_alpha_signs(tr.bare_model, state.alpha_grad_signs)
            if tr.average is not None:
                tr.average.update(tr.bare_model)
        _step_schedule(tr, applied)
        state.step += 1
        state.index += 1
        _count_skipped(tr, state, skipped)
        tock = time.perf_counter()
        log_step(tr, state, metrics, applied, tock - tick)
        if stats_step:
            log_memory(tr, state.step, out)
        if cfg.image_every > 0 and state.step % cfg.image_every == 0:
            log_images(tr, state.step, batch, out)
        validate_now = validation_due(tr.cfg, state.step) and state.step < cfg.steps
        saved = validate_now or (cfg.save_every > 0 and state.step % cfg.save_every == 0)
        if saved:  # on disk before validation, so a crash there loses no training
            save_training_checkpoint(tr, state)
        if validate_now:
            validate_and_record(tr, state)
        if stop_requested(tr):
            stop_at_boundary(tr, state, saved)
        tick = time.perf_counter()
        if state.step >= cfg.steps:
            return
    state.epoch += 1
    state.index = 0


def _steps(loader: DataLoader, accumulate: int) -> Any:
    """The loader's micro-batches in lists of ``accumulate``, one list per optimizer step (the
    sampler yields whole steps only)."""
    group: list = []
    for batch in loader:
        group.append(batch)
        if len(group) == accumulate:
            yield group
            group = []


REPLACED_GRACE = 10  # replacements always tolerated, so that the first few clips cannot trip the rate


def _count_replaced(tr: Trainer, state: TrainState, batch: Any) -> None:
    """Count (and log) samples that ``data.on_error=replace`` swapped; stop above the set rate."""
    replaced = [m["replaced"] for m in batch.meta if "replaced" in m]
    state.clips_read += len(batch.meta)
    for r in replaced:
        tr.logger.warning(f"step {state.step + 1}: sample {r['index']} replaced by {r['by']}: {r['error']}")
    state.replaced_total += len(replaced)
    if tr.cfg.data.on_error != "replace":
        return
    limit = tr.cfg.data.max_replaced_fraction
    # every rank decides together (one all-reduce a step, only under on_error=replace)
    if any_true(state.replaced_total > max(REPLACED_GRACE, limit * state.clips_read), tr.info):
        raise TooManyBadSamples(
            f"{state.replaced_total} of {state.clips_read} clips read on rank {tr.info.rank} were replaced "
            f"(a rank above data.max_replaced_fraction={limit}); run scripts/check_dataset.py on this config"
        )


def _step_schedule(tr: Trainer, applied: bool) -> None:
    """Advance the lr schedule every step, so lr depends on the step number alone."""
    if applied:
        tr.scheduler.step()
        return
    with warnings.catch_warnings():
        # "lr_scheduler.step() before optimizer.step()": intended when a step was skipped.
        warnings.simplefilter("ignore", UserWarning)
        tr.scheduler.step()


_SKIP_REASONS = {"loss": "non-finite loss", "gradient": "non-finite gradient norm"}


def _count_skipped(tr: Trainer, state: TrainState, skipped: Optional[str]) -> None:
    """Count skipped steps; stop after ``train.max_nonfinite`` non-finite ones in a row.

    A step the fp16 grad scaler skipped (``"amp"``) is counted apart and neither breaks nor
    extends the streak: the scaler lowers its scale and tries again, as designed.
    """
    if skipped == "amp":
        state.amp_skipped_total += 1
        return
    if skipped is None:
        state.nonfinite_streak = 0
        return
    state.nonfinite_streak += 1
    state.nonfinite_total += 1
    if skipped == "gradient":
        state.nonfinite_grad_total += 1
    tr.logger.warning(
        f"step {state.step}: {_SKIP_REASONS[skipped]}, update skipped "
        f"({state.nonfinite_streak} in a row, {state.nonfinite_total} in all)"
    )
    if state.nonfinite_streak >= tr.cfg.train.max_nonfinite:
        raise TrainingDiverged(
            f"stopped at step {state.step} after {state.nonfinite_streak} non-finite steps in a "
            f"row (train.max_nonfinite={tr.cfg.train.max_nonfinite}; the last: {_SKIP_REASONS[skipped]}); "
            "try a lower train.lr, train.amp=none or train.clip_grad"
        )


def stop_requested(tr: Trainer) -> bool:
    """Whether a stop signal reached any rank (a collective: every rank must ask)."""
    return tr.stop is not None and any_true(tr.stop.requested is not None, tr.info)


def stop_at_boundary(tr: Trainer, state: TrainState, saved: bool, during: str = "") -> None:
    """A stop signal arrived: save ``last.pt`` (unless this step just did) and end the run."""
    if not saved:
        save_training_checkpoint(tr, state)
    what = tr.stop.requested or "a stop signal on another rank"
    raise TrainingStopped(f"stopped by {what} at step {state.step}{during}; checkpoints/last.pt is saved and "
                          "the same command resumes", signal=tr.stop.requested)


def validate_and_record(tr: Trainer, state: TrainState) -> None:
    """Validate ``state.step``, whose checkpoint is on disk already; a stop during it ends the run
    (:class:`TrainingStopped`) with the step still to validate."""
    weights = tr.average.swapped_in(tr.bare_model) if tr.average is not None else contextlib.nullcontext()
    with weights:  # the weights evaluate.py will score
        finished = run_validation(tr, state.step, should_stop=lambda: stop_requested(tr))
    if not finished:
        stop_at_boundary(tr, state, saved=True, during=" (during its validation)")
    state.validated_step = state.step


def run_training(cfg: DictConfig, command: Optional[list[str]] = None) -> Path:
    """Train (or resume) the run ``<run.dir>/<run.name>`` to ``train.steps``; return its dir.

    On CPU denormals are flushed to zero unless ``train.flush_denormal=false`` (a trained
    network's steps otherwise take about twice as long, ppmstereo/runtime.py).
    """
    with flush_denormals(cfg.train.flush_denormal and computes_on_cpu(cfg.train.device)):
        return _run_training(cfg, command)


def _run_training(cfg: DictConfig, command: Optional[list[str]]) -> Path:
    info = init_distributed(cfg.train.device, cfg.train.ddp_backend, cfg.train.dist_timeout_minutes)
    tr: Optional[Trainer] = None
    previous = configure_determinism(cfg, info.device)
    stop = StopRequest.install(cfg.train.stop_signals)
    run_dir: Optional[Path] = None  # set once the run directory is ours to write
    try:
        # before anything is written: a changed experiment must not take over this run's files
        changes = refuse_other_experiment(cfg, Path(cfg.run.dir) / cfg.run.name, info)
        run_dir = prepare_run_dir(cfg, command, info)  # its barrier: every rank's handlers are in
        check_shared_dir(run_dir, info)
        seed_everything(cfg.train.seed + info.rank)
        tr = build_trainer(cfg, info, run_dir)
        tr.stop = stop
        if changes.allowed or changes.refused:
            tr.logger.warning(f"resuming with a changed config (train.resume_mismatch={cfg.train.resume_mismatch}): "
                              f"{changes.describe()}")
        state = restore_or_init(tr)
        _report(tr, "running", state.step)
        tr.logger.start(state.step)
        try:
            _train_to_end(tr, state)
        except TrainingStopped as stopped:
            tr.logger.info(str(stopped))
            _report(tr, "stopped", state.step, signal=stopped.signal)
        else:
            _report(tr, "finished", state.step)
        return run_dir
    except BaseException as exc:
        if run_dir is not None and info.is_main:
            _report_failure(run_dir, cfg, exc)
        raise
    finally:
        stop.uninstall()
        if tr is not None:
            tr.logger.close()
        cleanup_distributed()
        restore_determinism(previous)


def _report(tr: Trainer, state: str, step: int, **extra: Any) -> None:
    """Rank 0 writes ``status.json`` (ppmstereo/run_status.py)."""
    if tr.info.is_main:
        write_status(tr.run_dir, state, step, tr.cfg.train.steps, **extra)


def _report_failure(run_dir: Path, cfg: DictConfig, exc: BaseException) -> None:
    """``failed`` with the error, at the step ``last.pt`` holds (the previous record's)."""
    previous = read_status(run_dir) or {}
    error = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"
    try:
        write_status(run_dir, "failed", int(previous.get("step", 0)), cfg.train.steps, error=error)
    except OSError:
        pass  # the error that ended the run is the one to report


def _train_to_end(tr: Trainer, state: TrainState) -> None:
    """The epoch loop, final validation and save, and the replica check."""
    cfg = tr.cfg.train
    if state.validated_step < state.step and validation_due(tr.cfg, state.step):
        tr.logger.info(f"step {state.step} was saved but not validated (the run stopped during its "
                       "validation): validating it first")
        validate_and_record(tr, state)
        if state.step >= cfg.steps:
            save_training_checkpoint(tr, state)
    if state.step >= cfg.steps:
        tr.logger.info(f"run already complete at step {state.step} (train.steps={cfg.steps})")
        return
    tr.logger.info(
        f"training {tr.run_dir} from step {state.step} to {cfg.steps} on {tr.info.world_size} "
        f"process(es), device {tr.info.device}, batch {cfg.batch_size} per process"
    )
    while state.step < cfg.steps:
        train_one_epoch(tr, state)
    if cfg.save_every <= 0 or state.step % cfg.save_every != 0:
        save_training_checkpoint(tr, state)  # the final weights on disk before the final validation
    if validation_due(tr.cfg, state.step) and state.validated_step < state.step:
        validate_and_record(tr, state)
        save_training_checkpoint(tr, state)  # records that it was validated
    digest = check_replicas_in_sync(tr.bare_model, tr.info)
    if tr.info.enabled:
        tr.logger.info(f"replicas identical on {tr.info.world_size} ranks, weights sha1 {digest}")
    tr.logger.info(f"finished at step {state.step}; skipped {state.nonfinite_total} non-finite steps")
    tr.logger.flush()
