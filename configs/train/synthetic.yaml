# The embedded default: the tiny model on the procedural synthetic dataset, on a laptop CPU.
#   python train.py                       # this file
#   python train.py train.steps=100       # shorter
# Re-running the same command resumes from runs/synthetic_tiny/checkpoints/last.pt.
base: [../model/ppmstereo_tiny.yaml, ../data/synthetic.yaml]

run:
  name: synthetic_tiny

# 870 steps of batch 1 (870 clips of 5 frames, 64x128), at N = 3 (the tiny preset): sized to fit
# 15 minutes on a 2-core CPU whose 2048^2 matmul runs at 64 GMAC/s, with headroom; the measured
# runs, their machines and the derivation are in the README and docs/results.md. Chosen by 1-thread
# runs (validation EPE / δ3px on the 8 val clips, seed 0; docs/results.md): at N = 3 and
# K = 5, 870 steps reached 1.269 / 8.90 (lr 3e-3: 1.432 / 10.37; loss.gamma 0.8: 1.273 / 8.92);
# K = 3 at 960 steps 1.296 / 9.13 and, seed 1, 1.299 / 9.36. Earlier, at batch 2, lr 1e-3 and 3e-3
# were behind 2e-3, and a step of batch 1 cost 0.6x one of batch 2. lr 2e-3 (not the paper's 3e-4).
train:
  steps: 870
  batch_size: 1
  lr: 2.0e-3
  pct_start: 0.05
  amp: none
  device: auto
  save_every: 150
  keep_last: 2
  val_every: 435
  val_max_sequences: 4
  log_every: 10
  image_every: 50
