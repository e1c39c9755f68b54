"""Evaluation (docs/protocol.md): the paper's protocol, shared by validation and ``evaluate.py``.

- :mod:`~ppmstereo.evaluation.metrics`: ``sequence_metrics``, ``aggregate`` (pure functions).
- :mod:`~ppmstereo.evaluation.inference`: ``InputPadder``, ``window_plan``,
  ``windowed_inference``, ``streaming_inference``.
- :mod:`~ppmstereo.evaluation.sgbm`: ``SGBMBaseline`` (OpenCV StereoSGBM, fair and plain).
- :mod:`~ppmstereo.evaluation.evaluator`: ``run_evaluation``, ``evaluate_with_baselines``.

Submodules are imported where used, so importing the package stays cheap (no OpenCV import).
"""
