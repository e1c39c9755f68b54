"""Evaluate a checkpoint (or a baseline) on the test datasets: ``python evaluate.py [--config FILE ...]
[checkpoint=PATH] [key=value ...]``.

The model is rebuilt from the config stored in the checkpoint; ``model.*`` keys given on the
command line or in the ``--config`` files are applied to it when it still loads the weights
strictly (e.g. ``model.memory.k=3``), printed and recorded in ``result_eval.json``.

Defaults to ``configs/eval/synthetic.yaml`` and the newest run's ``checkpoints/last.pt`` under
``run.dir``; with ``eval.method=model`` the table also shows SGBM (fair and plain) and the
zero-prediction TEPE unless ``eval.baselines=false``. Presets: ``configs/eval/*.yaml``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from ppmstereo.cli import parse_config, run_cli

DEFAULT_CONFIG = str(Path(__file__).resolve().parent / "configs" / "eval" / "synthetic.yaml")


def main(argv: Optional[Sequence[str]] = None) -> dict:
    from ppmstereo.evaluation.evaluator import evaluate_with_baselines
    from ppmstereo.evaluation.model_keys import given_model_keys

    cfg, overrides, args = parse_config(argv, DEFAULT_CONFIG, description=__doc__.splitlines()[0],
                                        add_options=lambda parser: None)
    # model.* keys given here apply to the checkpoint's rebuilt model (ppmstereo/evaluation/model_keys.py)
    return evaluate_with_baselines(cfg, model_keys=given_model_keys(args.config, overrides))


if __name__ == "__main__":
    run_cli(main)
