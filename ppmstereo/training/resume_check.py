"""Refuse to resume another experiment: a changed option must not continue a run silently.

Re-running ``train.py`` resumes ``<run.dir>/<run.name>/checkpoints/last.pt``. Without this check
``train.py --config X model.memory.policy=xmem`` would continue the PPM run of ``X`` under its
``run.name`` and overwrite its paper trail. Before anything is written to the run directory, the
stored config is filled with today's defaults (so keys added since do not count as changes) and
compared key by key with the new one; every change outside :data:`RESUMABLE_CHANGES` refuses.
``train.resume_mismatch=allow`` continues anyway, and the changed keys are logged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Any, Optional

from omegaconf import DictConfig, OmegaConf

from ppmstereo.config import FROZEN_FILE_KEYS
from ppmstereo.errors import UserError

#: What may change between two jobs of one experiment (docs/cluster.md): the length of the run,
#: saving, logging and validation cadence, validation's own settings, the machinery (workers,
#: timeouts, stop signals, device, backend, compile), where things are (``run.dir``, dataset
#: roots copied per job, frozen parts' weight files), bad-file handling, the test-time iteration
#: count and evaluation settings. ``train.batch_size`` and ``train.accumulate_steps`` may change
#: only with the global batch unchanged (see :func:`global_batch`).
RESUMABLE_CHANGES: tuple[str, ...] = (
    "train.steps",
    "train.save_every", "train.keep_last", "train.log_every", "train.image_every",
    "train.val_every", "train.val_max_sequences", "train.val_amp",
    "train.num_workers", "train.dist_timeout_minutes", "train.stop_signals",
    "train.device", "train.ddp_backend", "train.compile", "train.compile_backend",
    "train.resume_mismatch", "train.batch_size", "train.accumulate_steps",
    "run.dir",
    "data.roots.*", "data.on_error", "data.max_replaced_fraction",
    "model.test_iters", *FROZEN_FILE_KEYS,
    "eval.*", "checkpoint",
)


class ResumeMismatch(UserError):
    """The command would resume a run whose stored config differs in a key that defines it."""


@dataclass
class ConfigChanges:
    """Keys whose value differs between a run's stored config and a new command's."""

    refused: list[tuple[str, Any, Any]] = field(default_factory=list)  # (key, old, new)
    allowed: list[tuple[str, Any, Any]] = field(default_factory=list)

    def describe(self, which: str = "all") -> str:
        """``key: old -> new, ...`` of the ``refused`` or ``allowed`` changes; ``all``: the
        refused ones, then the allowed ones after a ``;``."""
        if which == "all":
            return "; ".join(part for part in (self.describe("refused"), self.describe("allowed")) if part)
        items = self.refused if which == "refused" else self.allowed
        return ", ".join(f"{key}: {_short(old)} -> {_short(new)}" for key, old, new in items)


def global_batch(cfg: Any, world_size: int) -> int:
    """Clips per optimizer step over every rank: ``train.batch_size`` x processes x
    ``train.accumulate_steps``."""
    train = cfg["train"]
    return int(train["batch_size"]) * int(world_size) * int(train.get("accumulate_steps", 1))


def config_changes(stored: dict, now: DictConfig, stored_world: int, world_size: int) -> ConfigChanges:
    """Compare ``stored`` (a checkpoint's ``config``) with ``now`` key by key.

    ``stored`` is rebuilt through :func:`~ppmstereo.config.config_from_dict` (migrated, today's
    defaults filled in) first. A changed global batch (:func:`global_batch`) is refused as the
    pseudo-key ``global batch``.
    """
    from ppmstereo.config import config_from_dict

    old = OmegaConf.to_container(config_from_dict(stored), resolve=True)
    new = OmegaConf.to_container(now, resolve=True)
    flat_old, flat_new = _flatten(old), _flatten(new)
    changes = ConfigChanges()
    for key in sorted(set(flat_old) | set(flat_new)):
        before, after = flat_old.get(key), flat_new.get(key)
        if before == after:
            continue
        allowed = any(fnmatchcase(key, pattern) for pattern in RESUMABLE_CHANGES)
        (changes.allowed if allowed else changes.refused).append((key, before, after))
    batch_before, batch_after = global_batch(old, stored_world), global_batch(new, world_size)
    if batch_before != batch_after:
        changes.refused.append(("global batch (train.batch_size x processes x train.accumulate_steps)",
                                batch_before, batch_after))
    return changes


def check_resume(stored: dict, now: DictConfig, stored_world: int, world_size: int, run_dir: Path) -> ConfigChanges:
    """Raise :class:`ResumeMismatch` (one line, every refused key with old -> new) unless every
    change is resumable or ``train.resume_mismatch`` is ``allow``; return the changes."""
    changes = config_changes(stored, now, stored_world, world_size)
    if changes.refused and now.train.resume_mismatch != "allow":  # the config checked the choice
        raise ResumeMismatch(
            f"refusing to resume {run_dir}: its checkpoints/last.pt was trained with a different "
            f"config in {changes.describe('refused')}; nothing was written. Start a new run "
            "(run.name=...), or continue this one with the change: train.resume_mismatch=allow"
        )
    return changes


def check_last_checkpoint(cfg: DictConfig, run_dir: Path, world_size: int) -> Optional[tuple[int, ConfigChanges]]:
    """:func:`check_resume` against ``run_dir/checkpoints/last.pt``: (its step, the changes), or
    None when there is nothing to resume. The file is mapped, not read (its weights are not
    needed); a checkpoint without a stored config is not compared."""
    from ppmstereo.checkpoint import load_checkpoint

    last = run_dir / "checkpoints" / "last.pt"
    if not last.is_file():
        return None
    payload = load_checkpoint(last, mmap=True)
    if not payload.get("config"):
        return int(payload["step"]), ConfigChanges()
    changes = check_resume(payload["config"], cfg, int(payload.get("world_size", 1)), world_size, run_dir)
    return int(payload["step"]), changes


def refuse_other_experiment(cfg: DictConfig, run_dir: Path, info: Any) -> ConfigChanges:
    """:func:`check_last_checkpoint` on rank 0; every rank gets the decision, so all of them
    refuse together (exit 2) or go on."""
    from ppmstereo.training.distributed import gather_objects

    outcome: Any = ConfigChanges()
    if info.is_main:
        try:
            found = check_last_checkpoint(cfg, run_dir, info.world_size)
            outcome = found[1] if found is not None else outcome
        except Exception as exc:  # handed to every rank, raised there
            outcome = exc
    outcome = gather_objects(outcome, info)[0]
    if isinstance(outcome, BaseException):
        raise outcome
    return outcome


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted keys to leaves; lists are leaves."""
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


def _short(value: Any, limit: int = 120) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


__all__ = ["ConfigChanges", "check_last_checkpoint", "refuse_other_experiment", "RESUMABLE_CHANGES", "ResumeMismatch", "check_resume",
           "config_changes", "global_batch"]
