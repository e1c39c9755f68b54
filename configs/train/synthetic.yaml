# The embedded default: the tiny model on the procedural synthetic dataset, on a laptop CPU.
#   python train.py                       # this file
#   python train.py train.steps=100       # shorter
# Re-running the same command resumes from runs/synthetic_tiny/checkpoints/last.pt.
base: [../model/ppmstereo_tiny.yaml, ../data/synthetic.yaml]

data:
  synthetic:
    num_frames: 4  # training clips; the val and test clips keep data.synthetic.eval_frames (24)

run:
  name: synthetic_tiny

# 1070 steps of batch 1 (1070 clips of 4 frames, 64x128), at N = 3 (the tiny preset): sized to fit
# 15 minutes on a 2-core CPU whose 2048^2 matmul runs at 64 GMAC/s (six measured runs project to
# 13.0-15.0 minutes by the matmul ratio: the README and docs/results.md, with their machines).
# 960 steps, tried for headroom, scored 1.338 / 8.81 and 1.285 / 8.33 (test EPE / δ3px, seeds 0
# and 1) against 1.237 / 7.70 and 1.184 / 7.48 at 1070, behind SGBM. Chosen by 1-thread runs
# (validation EPE / δ3px on the 8 val clips; docs/results.md): a 4-frame step costs 0.81x a
# 5-frame one, and 1070 steps of 4 frames reached 1.287 / 8.91 (seed 0) and 1.276 / 8.58 (seed 1)
# where 870 of 5 reached 1.269 / 8.90 and 1.430 / 10.61 (the same trade as batch 1 over batch 2:
# more, smaller steps). At 5 frames: lr 3e-3 1.432 / 10.37, loss.gamma 0.8 1.273 / 8.92; K = 3 at
# 960 steps 1.296 / 9.13; at 4 frames lr 1.5e-3 1.329 / 9.40 (seed 0). Earlier, at batch 2, lr
# 1e-3 and 3e-3 were behind 2e-3. lr 2e-3 (not the paper's 3e-4). These validation numbers are
# in the paper's 20-frame windows; evaluate.py's default windows are in configs/eval/synthetic.yaml.
train:
  steps: 1070
  batch_size: 1
  lr: 2.0e-3
  pct_start: 0.05
  amp: none
  device: auto
  save_every: 150
  keep_last: 2
  val_every: 535
  val_max_sequences: 4
  log_every: 10
  image_every: 50
