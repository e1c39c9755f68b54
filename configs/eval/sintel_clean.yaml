# Sintel stereo, clean pass: all 23 training scenes, whole sequences, 1024x436 (docs/protocol.md).
# Paper columns: δ3px, TEPE, δt1px, δt3px (EPE always shown too).
#   python evaluate.py --config configs/eval/sintel_clean.yaml checkpoint=PATH data.roots.sintel=DIR
base: [../data/sintel.yaml]

eval:
  name: sintel_clean
  kernel_size: 20
  iters: 20
  columns: [epe, bad_3px, tepe, temp_bad_1px, temp_bad_3px]   # the paper's Sintel table
data:
  test:
    - {name: sintel, split: test, sample_len: -1, passes: [clean]}
