# Synthetic test split (the embedded default; no files needed): every test clip, whole
# (data.synthetic.eval_frames frames each, at the data preset's size), scored as the quick start's
# table (README): the tiny model in windows of its training clip length.
#   python evaluate.py                     # newest run's checkpoints/last.pt, plus SGBM baselines
#   python evaluate.py checkpoint=runs/synthetic_tiny/checkpoints/last.pt eval.baselines=false
#   python evaluate.py --config configs/eval/synthetic_protocol.yaml   # the paper's 20-frame windows
base: [../data/synthetic.yaml]

eval:
  name: synthetic
  # The paper tests with N = 20, twice the N = 10 it trains with. The tiny model is best at the
  # N it trains with (its model.test_iters; the validation runs are in configs/model/ppmstereo_tiny.yaml
  # and docs/results.md), so the embedded default tests at N = 3. The real-data presets keep N = 20;
  # eval.iters=20 gives the paper's count here too.
  iters: 3
  # Windows of 4 frames, one kept per window (stride 1): the clip length configs/train/synthetic.yaml
  # trains on. The paper's windows (20, stride 10) run its temporal parts on 5x longer clips than
  # the tiny model ever saw; on the 8 validation clips (two seeds, docs/results.md) 4 / stride 1
  # scored 1.202 / 8.26 / 0.734 (EPE / δ3px / TEPE) where 20 / 10 scored 1.282 / 8.75 / 0.742.
  # configs/eval/synthetic_protocol.yaml keeps the paper's windows (the memory ablations use it: a
  # 4-frame window leaves the memory at most 3 frames to pick from).
  kernel_size: 4
  stride: 1
  # both δ columns, and the EPE on the frames degraded on purpose (defocus + noise)
  columns: [epe, epe_degraded, bad_1px, bad_3px, tepe, temp_bad_1px, temp_bad_3px]
data:
  test:
    - {name: synthetic, split: test, sample_len: -1}
