# Dynamic Replica test split, the first 150 frames of each sequence, full resolution 1280x720
# (padded to 1280x736), k=20, N=20, fp32: the paper's protocol (docs/protocol.md).
# Paper columns: δ1px, TEPE, δt1px, δt3px (EPE always shown too).
#   python evaluate.py --config configs/eval/dynamic_replica_test.yaml checkpoint=PATH
base: [../data/dynamic_replica.yaml]

eval:
  name: dynamic_replica_test
  kernel_size: 20
  iters: 20
  amp: none
  columns: [epe, bad_1px, tepe, temp_bad_1px, temp_bad_3px]   # the paper's Dynamic Replica table
data:
  test:
    - {name: dynamic_replica, split: test, sample_len: -1, first_n_frames: 150}
