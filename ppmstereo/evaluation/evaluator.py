"""Run one method over the test datasets, print the paper's columns, write the results.

Every method (the learned model, SGBM fair/plain, the all-zero prediction) is a *predictor*
``(T, 3, H, W), (T, 3, H, W) -> (T, 1, H, W)`` and goes through the same loop, so baselines and
the model are measured identically. The pieces, one concern each:

- :mod:`~ppmstereo.evaluation.inference`: window planning, padding, windowed and streaming inference;
- :mod:`~ppmstereo.evaluation.model_predictor`: the checkpoint, read once, and the model's predictor;
- :mod:`~ppmstereo.evaluation.baselines`: SGBM fair / plain and the zero prediction;
- :mod:`~ppmstereo.evaluation.scoring`: the loop over sequences and its metrics;
- :mod:`~ppmstereo.evaluation.report`: ``result_eval.json``, ``results.md`` and the comparison.

This module wires them: :func:`run_evaluation` for one method, :func:`evaluate_with_baselines`
for the model and the baselines on the same data, with a ``comparison.md`` / ``comparison.json``
next to the model's results.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence

import torch
from omegaconf import DictConfig

from ppmstereo.config import with_updates
from ppmstereo.errors import UserError
from ppmstereo.evaluation.baselines import BASELINES, METHOD_LABELS, build_baseline
from ppmstereo.evaluation.inference import Predictor, resolve_stride
from ppmstereo.evaluation.model_predictor import load_evaluated_model, model_predictor, resolve_checkpoint
from ppmstereo.evaluation.report import (
    default_output_dir,
    eval_columns,
    format_comparison,
    format_report,
    summarize,
    write_comparison,
    write_results,
)
from ppmstereo.evaluation.scoring import evaluate_predictor
from ppmstereo.runtime import computes_on_cpu, flush_denormals, resolve_device
from ppmstereo.spec.choices import METHODS


def build_predictor(cfg: DictConfig, device: torch.device, checkpoint: Optional[Path],
                    model: Optional[torch.nn.Module] = None) -> Predictor:
    """The video predictor for ``cfg.eval.method`` (model weights from ``checkpoint`` unless the
    ``model`` is given)."""
    method = cfg.eval.method
    if method == "model":
        if model is None:
            model, _ = load_evaluated_model(cfg, device, checkpoint)
        return model_predictor(model, cfg.eval)
    if method in METHOD_LABELS:
        return build_baseline(method, cfg.eval)
    raise UserError(f"eval.method must be one of {METHODS}, got {method!r}")


def validate_eval_config(cfg: DictConfig) -> None:
    """Reject impossible eval settings up front, with one-line messages (the choices were checked
    where the config was read, ``load_config``)."""
    ev = cfg.eval
    if ev.iters < 1:
        raise UserError(f"eval.iters must be >= 1, got {ev.iters}")
    try:
        resolve_stride(ev.kernel_size, ev.stride)
    except ValueError as exc:
        raise UserError(f"eval.kernel_size/eval.stride: {exc}") from None


def _build_test_dataset(cfg: DictConfig) -> Any:
    """``build_dataset(cfg.data, "test")``; its config and format errors become user errors."""
    from ppmstereo.data import build_dataset

    try:
        dataset = build_dataset(cfg.data, "test")
    except ValueError as exc:  # unknown dataset/split, bad dataset tree (DatasetFormatError)
        raise UserError(f"cannot build the test datasets: {exc}") from exc
    if len(dataset) == 0:
        raise UserError(f"the test datasets {[s.name for s in cfg.data.test]} hold no sequences")
    return dataset


def run_evaluation(cfg: DictConfig, dataset: Any = None, model_keys: Sequence[str] = ()) -> dict[str, Any]:
    """Evaluate ``cfg.eval.method`` on ``build_dataset(cfg.data, "test")`` and write the results.

    Args:
        cfg: the resolved config. For ``method=model`` the weights come from ``cfg.checkpoint``
            (default: the newest ``<run.dir>/*/checkpoints/last.pt``).
        dataset: an already built test dataset to reuse (e.g. across baselines); built from
            ``cfg.data`` when ``None``.
        model_keys: the ``model.*`` keys the user gave (relative to ``model``), applied to the
            checkpoint's model when it still loads strictly (``evaluation/model_keys.py``).

    Returns:
        ``sequences`` (per-sequence ``name``, ``frames``, ``metrics``), ``aggregate``,
        ``zero_tepe`` (aggregate TEPE of the all-zero prediction, ``None`` without frame pairs),
        ``zero_aggregate``, ``num_sequences``, ``num_frames``, ``num_without_gt``,
        ``output_dir``, ``method``, ``checkpoint``, ``columns``, ``protocol``, and
        ``model_keys`` (``{"model.<key>": {"checkpoint": old, "evaluated": new}}``) when a
        given key changed the model.
    """
    validate_eval_config(cfg)
    with flush_denormals(cfg.eval.flush_denormal and computes_on_cpu(cfg.eval.device)):  # ppmstereo/runtime.py
        return _run_evaluation(cfg, dataset, model_keys)


def _run_evaluation(cfg: DictConfig, dataset: Any, model_keys: Sequence[str]) -> dict[str, Any]:
    ev = cfg.eval
    checkpoint = resolve_checkpoint(cfg) if ev.method == "model" else None
    device = resolve_device(ev.device, option="eval.device")
    out_dir = default_output_dir(cfg, checkpoint)
    existing = out_dir / "result_eval.json"
    if existing.exists() and not ev.overwrite:
        raise UserError(f"{existing} exists (an earlier evaluation): eval.overwrite=true replaces it, "
                        "eval.output_dir=DIR writes elsewhere")
    if dataset is None:
        dataset = _build_test_dataset(cfg)
    model, applied, label = None, {}, METHOD_LABELS.get(ev.method, ev.method)
    if ev.method == "model":  # the checkpoint is read once: its weights, config and records
        from ppmstereo.checkpoint import load_checkpoint
        from ppmstereo.model_loading import payload_label

        payload = load_checkpoint(checkpoint)
        model, applied = load_evaluated_model(cfg, device, checkpoint, model_keys, payload)
        label = payload_label(payload, ev.use_ema)
        del payload
    predictor = build_predictor(cfg, device, checkpoint, model=model)

    results = evaluate_predictor(
        predictor,
        dataset,
        tepe=ev.tepe,
        max_sequences=ev.max_sequences,
        prediction_dir=out_dir / "predictions",
        save_all=ev.save_predictions,
        desc=f"eval {ev.method}",
        abs_disparity=ev.abs_disparity and ev.method == "model",
    )
    dropout = any(r.flag_frames.get("dropout") for r in results)
    columns = eval_columns(ev.columns, ev.tepe, dropout)
    summary = summarize(cfg, results, len(dataset), out_dir, checkpoint, columns, label)
    if applied:
        summary["model_keys"] = applied
    report = format_report(summary, results, columns)
    print(report)
    write_results(out_dir, summary, report)
    print(f"wrote {out_dir / 'result_eval.json'} and {out_dir / 'results.md'}\n")
    return summary


def evaluate_with_baselines(cfg: DictConfig, model_keys: Sequence[str] = ()) -> dict[str, Any]:
    """``run_evaluation`` for ``cfg.eval.method`` and, for the model with ``eval.baselines``, also
    SGBM fair and plain on the same data; prints and writes a comparison table.

    Returns:
        ``{method: run_evaluation(...) result}`` for every method run, plus ``"comparison"``
        (the markdown table) when baselines ran.
    """
    validate_eval_config(cfg)
    if cfg.eval.method != "model" or not cfg.eval.baselines:
        return {cfg.eval.method: run_evaluation(cfg, model_keys=model_keys)}
    checkpoint = resolve_checkpoint(cfg)  # fail before any work if there is none
    cfg = with_updates(cfg, {"checkpoint": str(checkpoint)})
    dataset = _build_test_dataset(cfg)
    out = {"model": run_evaluation(cfg, dataset, model_keys)}
    model_dir = Path(out["model"]["output_dir"])
    for method in BASELINES:
        sub = with_updates(
            # the model's result was allowed into model_dir: its baselines there follow it
            cfg, {"eval.method": method, "eval.output_dir": str(model_dir / "baselines" / method),
                  "eval.overwrite": True}
        )
        out[method] = run_evaluation(sub, dataset)
    columns = eval_columns(cfg.eval.columns, cfg.eval.tepe, "num_dropout_frames" in out["model"])
    out["comparison"] = format_comparison(out, columns)
    print(out["comparison"])
    write_comparison(model_dir, out)
    return out


__all__ = ["build_predictor", "evaluate_with_baselines", "run_evaluation", "validate_eval_config"]
