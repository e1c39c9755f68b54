"""The config schema: typed dataclasses, one per box, composed into :class:`Config`.

YAML files under ``configs/`` hold deltas over these defaults (``ppmstereo/spec/loader.py`` reads
them). Each node whose kind is a catalog name (``model.network``, ``model.encoder.kind``,
``model.context.kind``, ``model.memory.policy``) has an ``options`` mapping beside it: the kind's
own options by name, checked against the catalog at load; a resolved config holds those of the
kind in use only. Imports no torch (``ppmstereo/spec/``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

# --------------------------------------------------------------------------------------------
# Model (paper §3; docs/paper_vs_code.md). Defaults follow the paper; the released code's choices are options.
# --------------------------------------------------------------------------------------------


#: keys naming a local file that initialises a frozen part; a checkpoint carries those tensors
FROZEN_FILE_KEYS = ("model.context.weights", "model.encoder.vda.weights")


@dataclass
class VDAConfig:
    """Frozen Video Depth Anything Small of ``model.encoder.kind=vda_fpn`` (PPMStereo_VDA)."""

    weights: Optional[str] = None  # local video_depth_anything_vits.pth (never downloaded); needed to train
    taps: str = "rn"  # rn (reading A: layer1..4_rn) | paths (reading B: path_2..4, layer4_rn); docs/paper_vs_code.md
    normalize: str = "none"  # none (the release: [-1, 1] images) | imagenet (upstream's own inference)


@dataclass
class EncoderConfig:
    """Feature encoder (RAFT-style residual CNN, 1/4) and the SST block at 1/16.

    ``kind=vda_fpn`` is PPMStereo_VDA's encoder (ppmstereo/encoder/vda_fpn.py): its widths are fixed,
    so ``stem_channels``, ``stage_channels`` and ``norm`` are not read and ``feature_dim`` must be 256.
    """

    kind: str = "cnn"  # cnn (DynamicStereo / PPMStereo) | vda_fpn (PPMStereo_VDA, frozen VDA-S features)
    vda: VDAConfig = field(default_factory=VDAConfig)
    feature_dim: int = 256  # fnet output channels at 1/4
    stem_channels: int = 64  # conv7x7/s2 width
    stage_channels: List[int] = field(default_factory=lambda: [64, 96, 128])
    norm: str = "instance"  # instance | batch | group | none
    sst_depth: int = 4  # rounds of self/cross/temporal attention at 1/16
    sst_heads: int = 8
    time_embed_frames: int = 5  # learned time embedding size, interpolated to other T
    sst_temporal: bool = True  # false: no temporal attention in the SST (ours: the temporally blind control)
    options: Dict[str, Any] = field(default_factory=dict)  # a registered encoder kind's own options, by kind


@dataclass
class ContextConfig:
    """Context (net, inp) of every scale: the left feature split, averaged with an extra encoder."""

    kind: str = "convnext_v2_fpn"  # split (DynamicStereo) | convnext_v2_fpn (PPMStereo) | cnn (ours)
    weights: Optional[str] = None  # local ConvNeXt-V2-Tiny state dict to train convnext_v2_fpn
    base_channels: int = 64  # cnn: stem width
    norm: str = "instance"  # cnn: trunk normalisation
    options: Dict[str, Any] = field(default_factory=dict)  # a registered context kind's own options, by kind


@dataclass
class CorrConfig:
    """1-D epipolar correlation pyramid (§3.3)."""

    impl: str = "reg"  # reg (stored volume) | alt (computed on the fly)
    levels: int = 4
    radius: int = 4
    # floor: the releases' avg-pool (an odd level width drops its last column; the released
    # presets equal the release at every width) | ceil: ours (keeps it; any width >= 32 works).
    pool: str = "floor"


@dataclass
class UpdateConfig:
    """Update block of every scale, as released (§3.4). Defaults: PPMStereo; DynamicStereo in its preset."""

    motion_dim: int = 128  # F_cost channels incl. the 2 flow channels (= value dim)
    corr_dims: List[int] = field(default_factory=lambda: [256, 192])  # correlation layers
    flow_dims: List[int] = field(default_factory=lambda: [128, 64])  # flow layers
    corr_mixer: bool = True  # PPMStereo: depthwise/pointwise mixer on the correlation (else 1x1 conv)
    motion_state_dim: int = 64  # PPMStereo's recurrent motion state (0 = none, DynamicStereo)
    gru_horizontal: List[int] = field(default_factory=lambda: [15, 5])  # z/r kernels along W ([5] DS)
    gru_kernel_v: int = 5  # vertical (1, k, 1) kernel
    gru_kernel_t: int = 5  # temporal (k, 1, 1) kernel
    head_hidden: int = 256  # 3-D flow head width
    mask_hidden: int = 256  # convex-upsampling mask head width
    upsample: str = "convex3d"  # convex3d (PPMStereo's mask_3d) | convex2d (DynamicStereo)
    attention_1_16: bool = True  # time + space attention on the 1/16 GRU input
    attention_heads: int = 8
    attention_time: bool = True  # false: the 1/16 attention keeps only its spatial half (ours: blind control)
    head_kernel_t: int = 3  # temporal kernel of the 3-D flow head; 1 = per frame (ours: blind control)
    confidence: bool = True  # confidence head u (PPMStereo); DynamicStereo has none
    conf_hidden: int = 128
    memory_input: bool = True  # GRU input [inp, F_cost, F_agg] (PPMStereo) or [inp, F_cost] (DS)


@dataclass
class MemoryConfig:
    """PPM memory and its variants (§3.6, Algorithm 1; ablations of Tables 2-5)."""

    policy: str = "ppm"  # none | full | memflow | latest | random | xmem | rmem | ppm, or one you register
    k: int = 5  # frames read per query (top-K)
    qk_dim: int = 128  # query/key channels of to_qk
    play: bool = True  # off: plain read-out of the picked frames
    weights: str = "sum"  # play's key weights: sum (S / sum S, paper) | mean (S / mean S, released code) | none
    pe: str = "learned"  # play's temporal PE: learned (interpolated) | sinusoid (released code) | none
    pe_frames: int = 5  # learned PE size = training clip length
    softmax_scale: str = "sqrt"  # sqrt (1/sqrt(D)) | official (c^-1/2 log_12000(2c))
    # Initialisation (neither paper nor release specifies one; ours; docs/memory.md). Weights loaded from
    # a checkpoint replace it, so it never changes a converted released network.
    qk_init: str = "default"  # default (PyTorch conv init, q and k independent) | tied (k rows = q rows)
    qk_init_gain: float = 1.0  # factor on the initial to_qk weights (logits scale with its square)
    pe_init_std: float = 0.02  # std of the learned temporal PE table at init
    v_init: str = "default"  # default (PyTorch conv init) | identity (to_v = I: v = F_cost at init)
    alpha_init: float = 0.0  # the read-out gain alpha at init (released: 0, the gate starts closed)
    readout_dtype: str = "auto"  # auto (autocast's) | bf16 (the release casts q, k, v to bf16, out to fp32)
    # Each policy's own hyperparameters, by policy name, e.g. options.ppm.similarity, options.rmem.ucb_c:
    # declared in the catalog (ppmstereo/spec/builtins.py); the policy in use's, defaults filled in, at load.
    options: Dict[str, Any] = field(default_factory=dict)


@dataclass
class ModelConfig:
    # the network family (the catalog's networks): ppmstereo (PPMStereo, PPMStereo_VDA and
    # DynamicStereo, built from the sections below) or a peer registered beside it
    network: str = "ppmstereo"
    options: Dict[str, Any] = field(default_factory=dict)  # a network's own options, by network
    hidden_dim: int = 128  # GRU hidden (net) channels
    context_dim: int = 128  # context (inp) channels
    train_iters: int = 10  # N during training: N/2 at 1/16, N/2 at 1/8, N at 1/4
    test_iters: int = 20
    # The flow handed to the next scale (model.py): "released" = -scale * up(flow), the sign flip
    # both releases compute (their weights need it); "consistent" = scale * up(flow), the paper's
    # coarse-to-fine reading (ours for training from scratch: the finer stage starts at the coarse
    # estimate instead of its mirror image).
    handoff: str = "released"
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    context: ContextConfig = field(default_factory=ContextConfig)
    corr: CorrConfig = field(default_factory=CorrConfig)
    update: UpdateConfig = field(default_factory=UpdateConfig)
    memory: MemoryConfig = field(default_factory=MemoryConfig)


@dataclass
class LossConfig:
    """Disparity sequence loss + confidence loss (§3.7)."""

    gamma: float = 0.9
    gamma_mode: str = "paper"  # paper gamma^(N-n) | official 0.9^(15/(N-1)) normalised decay
    # the decay of L_conf: same (as gamma_mode: the release) | paper gamma^(N-n) (the paper's
    # L_conf) | official
    conf_gamma_mode: str = "same"
    conf_weight: float = 1.0
    conf_target: str = "paper"  # paper exp(-|e|/sigma) detached | official exp(-0.9|e|/7)+0.01
    conf_sigma: float = 5.0
    max_disparity: float = 512.0  # valid = finite GT and 0 < d < max_disparity
    pooling: str = "mean"  # mean (ours) | per_frame (the release: the loss divided by T)
    max_temporal_norm: Optional[float] = None  # the release: 700, sqrt(sum_t d_t^2) over the clip


# --------------------------------------------------------------------------------------------
# Data (docs/data.md)
# --------------------------------------------------------------------------------------------


@dataclass
class DatasetSpec:
    """One dataset in a mixture: ``name`` is a registry key, ``repeat`` oversamples it."""

    name: str = "synthetic"  # synthetic | sceneflow | dynamic_replica | sintel | south_kensington
    split: str = "train"  # the dataset's own split name (train | valid | test | ...)
    repeat: int = 1
    sample_len: int = 5  # clip length; -1 = whole sequence (eval)
    passes: List[str] = field(default_factory=lambda: ["clean"])  # clean | final
    subsets: List[str] = field(default_factory=lambda: ["FlyingThings3D", "Monkaa", "Driving"])
    first_n_frames: int = -1  # evaluation: keep only the first n frames of each sequence
    things_test_subset: bool = False  # SceneFlow: the 40 held-out FlyingThings3D sequences
    sequences: List[str] = field(default_factory=list)  # restrict to these names (empty = all)
    # a non-train split: first (one clip per sequence) | tiled (every non-overlapping sample_len
    # window, as the release trains on Dynamic Replica valid); Dynamic Replica only
    windows: str = "first"


@dataclass
class SyntheticConfig:
    """The procedural stereo-video dataset, the embedded default."""

    num_train: int = 2000
    num_val: int = 8
    num_test: int = 16
    num_frames: int = 5  # frames per clip for train; val/test use eval_frames
    eval_frames: int = 24
    height: int = 64
    width: int = 128
    seed: int = 0
    clean: bool = False
    degraded_prob: float = 0.2  # per frame: defocus + strong noise, flagged in sample["degraded"]
    dropout_prob: float = 0.0  # per frame t >= 1: right view pixel-shuffled (no stereo signal), sample["dropout"]


#: ``data.roots``' defaults; the mapping is open: a registered dataset of any name reads
#: ``data.roots.<name>`` (ppmstereo/data/registry.py says which key is missing)
DEFAULT_ROOTS = {
    "sceneflow": "datasets/SceneFlow",
    "dynamic_replica": "datasets/dynamic_replica",
    "sintel": "datasets/sintel_stereo",
    "south_kensington": "datasets/south_kensington",
}


@dataclass
class AugmentConfig:
    """DynamicStereo's training augmentation; off for evaluation."""

    enabled: bool = False
    crop_size: List[int] = field(default_factory=lambda: [320, 512])  # (H, W)
    min_scale: float = -0.2  # log2 scale range
    max_scale: float = 0.4
    stretch_prob: float = 0.8
    max_stretch: float = 0.2
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: List[float] = field(default_factory=lambda: [0.0, 1.4])
    hue: float = 0.159  # 0.5 / pi
    asymmetric_prob: float = 0.2
    eraser_prob: float = 0.5
    eraser_views: str = "right"  # right (ours) | both (DynamicStereo, the release; ppmstereo.data.augment)
    eraser_fill: str = "image_mean"  # image_mean (ours) | first_left_mean (DynamicStereo, the release)
    # [lo, hi) px of a rectangle side; null: 50-100 px at a 320-px crop, scaled with the crop's
    # shorter side (ours); DynamicStereo and the release: [50, 100] whatever the crop
    eraser_size: Optional[List[int]] = None
    yjitter: bool = True
    seed: int = 0  # per-sample generators are seeded from (seed, epoch, index, repeat)


@dataclass
class DataConfig:
    train: List[DatasetSpec] = field(default_factory=lambda: [DatasetSpec()])
    val: List[DatasetSpec] = field(
        default_factory=lambda: [DatasetSpec(name="synthetic", split="val", sample_len=-1)]
    )
    test: List[DatasetSpec] = field(
        default_factory=lambda: [DatasetSpec(name="synthetic", split="test", sample_len=-1)]
    )
    roots: Dict[str, str] = field(default_factory=lambda: dict(DEFAULT_ROOTS))
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    # training: a corrupt or missing file raises (default) | replace (ppmstereo.data.faults)
    on_error: str = "raise"
    max_replaced_fraction: float = 0.001  # on_error=replace: stop when more of the clips read were replaced

# --------------------------------------------------------------------------------------------
# Run, training, evaluation
# --------------------------------------------------------------------------------------------


@dataclass
class RunConfig:
    name: str = "default"
    dir: str = "runs"


@dataclass
class TrainConfig:
    steps: int = 2000
    batch_size: int = 2  # per process and micro-batch
    # micro-batches per optimizer step: global batch = batch_size x processes x accumulate_steps;
    # the step equals that many ranks' (ppmstereo/training/loop.py train_step, docs/training.md)
    accumulate_steps: int = 1
    # recompute each refinement iteration in backward instead of keeping its activations
    # (torch.utils.checkpoint, use_reentrant=False): less memory, about one more forward of the
    # update blocks per step, the same gradients (docs/training.md)
    activation_checkpointing: bool = False
    lr: float = 3e-4
    weight_decay: float = 1e-5
    eps: float = 1e-8
    pct_start: float = 0.01  # one-cycle warm-up fraction
    clip_grad: float = 1.0
    # moving average of the weights, avg <- d * avg + (1 - d) * w per step (ours; 0 = off, as in
    # the paper's recipes); validation, evaluate.py and the demo then use it (ppmstereo/weight_average.py)
    ema_decay: float = 0.0
    amp: str = "none"  # none | bf16 | fp16 (with a grad scaler)
    tf32: bool = False  # CUDA: fp32 matmuls in TF32 (the release sets matmul precision "high")
    compile: bool = False
    # torch.compile backend: inductor (the fast one, for GPUs; its cost on a 2-core CPU is in
    # docs/benchmarks.md) or a light one such as aot_eager_decomp_partition for checking graphs.
    compile_backend: str = "inductor"
    num_workers: int = 0
    seed: int = 0
    save_every: int = 500
    keep_last: int = 2
    val_every: int = 0  # 0 = only at the end, -1 = never
    val_max_sequences: int = -1  # validate on the first n sequences of data.val (-1 = all)
    # validation's precision: auto = bf16 on CUDA (an fp32 full-resolution window needs ~33 GiB,
    # docs/benchmarks.md), fp32 on CPU | none | bf16. eval.amp (evaluation tables) is separate.
    val_amp: str = "auto"
    dist_timeout_minutes: float = 30.0  # a collective waiting longer fails the job (NCCL watchdog)
    stop_signals: List[str] = field(default_factory=lambda: ["SIGTERM", "SIGUSR1"])  # save last.pt, exit
    # resuming last.pt with a changed experiment: refuse (exit 2, keys named) | allow (keys logged);
    # what may always change is listed in ppmstereo/training/resume_check.py (docs/cluster.md)
    resume_mismatch: str = "refuse"
    log_every: int = 10
    image_every: int = 200
    max_nonfinite: int = 5  # stop after this many skipped steps in a row (non-finite loss or gradient norm)
    init_weights: Optional[str] = None  # fine-tune from these weights (not a resume)
    allow_missing_keys: bool = False
    allow_unexpected_keys: bool = False
    ddp_backend: str = "auto"  # auto (nccl on GPU, gloo on CPU) | nccl | gloo
    device: str = "auto"  # auto | cpu | cuda
    find_unused_parameters: bool = False  # DDP: needed only if some parameters get no gradient
    deterministic: bool = False  # deterministic kernels on CUDA as well (CPU training always uses them)
    flush_denormal: bool = True  # CPU: flush denormal floats to zero (2x faster steps; ppmstereo/runtime.py)


@dataclass
class EvalConfig:
    method: str = "model"  # model | sgbm | sgbm_plain | zero
    kernel_size: int = 20
    stride: Optional[int] = None  # None = kernel_size // 2
    # released: a clip of exactly kernel_size frames runs in two windows, as the releases do |
    # single_at_kernel: ours, one window (ppmstereo.evaluation.inference.window_plan)
    windows: str = "released"
    # Score |prediction| as both releases' test loops do (a negative disparity counts by its
    # magnitude); false scores the signed prediction. Model predictions only.
    abs_disparity: bool = True
    iters: int = 20
    amp: str = "none"
    tepe: str = "signed"  # signed (DynamicStereo) | abs (Stereo Any Video)
    # default: <run dir>/eval/<checkpoint stem>/<preset>/ (a checkpoint in checkpoints/: the folder
    # above), or <run.dir>/eval/<preset>/<method>/ for a baseline; a given path is used as given
    output_dir: Optional[str] = None
    overwrite: bool = False  # replace an existing result_eval.json (else the evaluation refuses)
    max_sequences: int = -1
    device: str = "auto"
    sgbm_num_disparities: int = 64
    sgbm_block_size: int = 5
    name: Optional[str] = None  # preset name for the output dir; default: the test dataset names
    baselines: bool = True  # method=model: also run sgbm, sgbm_plain for the comparison table
    use_ema: bool = True  # a checkpoint with a weight average (train.ema_decay) is scored with it
    inference: str = "windowed"  # windowed (docs/protocol.md) | streaming (carry memory across windows)
    save_predictions: bool = False  # write predictions/<sequence>.npy (always for data without GT)
    memory_stats: bool = True  # windowed: record alpha, attention entropy, share, picks (result_eval.json)
    flush_denormal: bool = True  # CPU: flush denormal floats to zero (ppmstereo/runtime.py)
    # The table's columns (ppmstereo.evaluation.report.COLUMNS); each eval preset lists the
    # paper's for its data (Sintel: δ3px, Dynamic Replica: δ1px; docs/protocol.md).
    columns: List[str] = field(default_factory=lambda: [
        "epe", "bad_1px", "bad_3px", "tepe", "temp_bad_1px", "temp_bad_3px"])


#: The config layout's version, stored in every checkpoint; ``ppmstereo/spec/migrate.py`` reads
#: older ones. 2: ``model.memory.use_*`` flags merged into their kind keys; ``return_trace`` removed.
#: 3: the policies' own keys moved to ``model.memory.options.<policy>``. 4: ``model.network``,
#: ``imports`` and ``options`` beside every catalog kind; a config holds the options of the kinds
#: in use only.
CONFIG_VERSION = 4


@dataclass
class Config:
    version: int = CONFIG_VERSION  # of the config layout (see CONFIG_VERSION)
    run: RunConfig = field(default_factory=RunConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: Optional[str] = None  # evaluate.py: weights to evaluate
    # plug-ins imported before the config is checked: module names or .py files (relative to the
    # config file that lists them; on the command line, to the working directory). Resolved, each
    # is {name: as given, path: the absolute file} (ppmstereo/spec/plugins.py).
    imports: List[Any] = field(default_factory=list)

