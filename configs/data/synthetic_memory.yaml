# The memory ablation's own data (docs/results.md; scripts/ablate.py --data-config): the embedded synthetic
# videos with 8-frame training clips instead of 5. With 5 frames and K = 5 every policy holds every
# frame of the clip during training, so PPM's pick never chooses and `ppm`, `full` and `latest`
# train nearly alike; with 8 frames each query reads 5 of 8. The test split (24-frame clips, one
# frame in five degraded) and the metrics are the embedded default's.
base: [synthetic.yaml]
data:
  synthetic:
    num_frames: 8
