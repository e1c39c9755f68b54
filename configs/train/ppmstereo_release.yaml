# The PPMStereo release's training recipe (cocowy1/PPMStereo @69e9e5e: train.py, its loss, its
# augmentor and its data mixture), after the minimal repairs it needs to run at all
# (docs/training.md lists them: the model's (predictions, confidences) pair reaches the loss with
# its confidence term, Dynamic Replica depth is read, a valid-split sample is a training sample).
# The released network (ppmstereo_official), 320x512 crops, 5-frame clips, N = 10, AdamW lr 3e-4,
# one-cycle over steps + 100 (as both releases), 200k steps, 2 clips per GPU:
#   torchrun --standalone --nproc_per_node 8 train.py --config configs/train/ppmstereo_release.yaml
base: [../model/ppmstereo_official.yaml]

run:
  name: ppmstereo_release

data:
  train:
    # SceneFlow finalpass only (the release builds the clean set and never uses it), x50
    - {name: sceneflow, split: train, sample_len: 5, passes: [final], repeat: 50}
    # Dynamic Replica train and valid, x50; valid in non-overlapping 5-frame windows
    - {name: dynamic_replica, split: train, sample_len: 5, repeat: 50}
    - {name: dynamic_replica, split: valid, sample_len: 5, windows: tiled, repeat: 50}
  val:  # the release validates on test sets; Dynamic Replica test is disjoint from its training data
    - {name: dynamic_replica, split: test, sample_len: 40}
  test:
    - {name: dynamic_replica, split: test, sample_len: 150}
  augment:
    enabled: true
    crop_size: [320, 512]
    # scale 2^U(-0.2, 0.4): the release's README training command passes --spatial_scale -0.2 0.4,
    # as DynamicStereo's recipe (which the paper follows) does; its argparse default [0.2, 0.4]
    # applies only to a command without the flag (data.augment.min_scale=0.2 gives it)
    min_scale: -0.2
    max_scale: 0.4
    eraser_views: both
    eraser_fill: first_left_mean
    eraser_size: [50, 100]        # sides of 50-99 px whatever the crop, as the release draws them

model:
  train_iters: 10
  memory:
    readout_dtype: bf16           # the release casts q, k, v to bf16 for flash attention, output to fp32

loss:
  gamma_mode: official            # 0.9^(15/(N-1))
  conf_target: official           # exp(-0.9|e|/7) + 0.01, not detached
  conf_weight: 1.0                # |e| + |target - u| per pixel, one mean
  pooling: per_frame              # the release divides its pooled loss by T
  max_temporal_norm: 700          # valid only where sqrt(sum_t d_t^2) < 700 over the clip

train:
  device: cuda                    # a node whose CUDA is broken fails at once (train.device=cpu to try on a CPU)
  steps: 200000
  batch_size: 2                   # per GPU
  lr: 3.0e-4
  weight_decay: 1.0e-5
  eps: 1.0e-8
  pct_start: 0.01
  clip_grad: 0.99
  amp: none                       # fp32 ...
  tf32: true                      # ... with TF32 matmuls (set_float32_matmul_precision("high"))
  num_workers: 8
  save_every: 5000
  keep_last: 3
  val_every: 10000
  val_max_sequences: 8
  log_every: 50
  image_every: 1000
