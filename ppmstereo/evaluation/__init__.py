"""Evaluation (docs/protocol.md): the paper's protocol, shared by validation and ``evaluate.py``.

- :mod:`~ppmstereo.evaluation.metrics`: ``sequence_metrics``, ``aggregate`` (pure functions).
- :mod:`~ppmstereo.evaluation.inference`: ``InputPadder``, ``window_plan``,
  ``windowed_inference``, ``streaming_inference``.
- :mod:`~ppmstereo.evaluation.sgbm`: ``SGBMBaseline`` (OpenCV StereoSGBM, fair and plain).
- :mod:`~ppmstereo.evaluation.model_predictor`: the checkpoint (read once) and the model's predictor.
- :mod:`~ppmstereo.evaluation.baselines`: SGBM fair / plain and the zero prediction as predictors.
- :mod:`~ppmstereo.evaluation.scoring`: ``evaluate_predictor``, the one loop over sequences.
- :mod:`~ppmstereo.evaluation.report`: ``result_eval.json``, ``results.md``, the comparison.
- :mod:`~ppmstereo.evaluation.evaluator`: ``run_evaluation``, ``evaluate_with_baselines`` (the wiring).

Submodules are imported where used, so importing the package stays cheap (no OpenCV import).
"""
