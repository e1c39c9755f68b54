# Synthetic test split (the embedded default; no files needed): every test clip, whole
# (data.synthetic.eval_frames frames each, at the data preset's size).
#   python evaluate.py                     # newest run's checkpoints/last.pt, plus SGBM baselines
#   python evaluate.py checkpoint=runs/synthetic_tiny/checkpoints/last.pt eval.baselines=false
base: [../data/synthetic.yaml]

eval:
  name: synthetic
  # The paper tests with N = 20, twice the N = 10 it trains with. The tiny model is best at the
  # N it trains with (its model.test_iters; the validation runs are in configs/model/ppmstereo_tiny.yaml
  # and docs/results.md), so the embedded default tests at N = 3. The real-data presets keep N = 20;
  # eval.iters=20 gives the paper's count here too.
  iters: 3
  # both δ columns, and the EPE on the frames degraded on purpose (defocus + noise)
  columns: [epe, epe_degraded, bad_1px, bad_3px, tepe, temp_bad_1px, temp_bad_3px]
data:
  test:
    - {name: synthetic, split: test, sample_len: -1}
