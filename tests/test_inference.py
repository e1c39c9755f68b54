"""Windowed inference: padding, window plan and stitching (docs/protocol.md), streaming."""

from types import SimpleNamespace

import pytest
import torch
from torch import nn

from ppmstereo.errors import UserError
from ppmstereo.evaluation.inference import (
    InputPadder,
    carry_memory_states,
    streaming_inference,
    streaming_plan,
    window_plan,
    windowed_inference,
)

T_VALUES = (1, 7, 15, 20, 23, 41)


class WindowOracle(nn.Module):
    """Stand-in model: channel 0 of the left view holds the global frame index; it returns
    ``frame + 1000 * window_start + 100000 * window_length`` so each output frame tells which
    window produced it. Refuses sides that are not multiples of 32, like the real model."""

    def __init__(self) -> None:
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(()))
        self.calls: list[dict] = []

    def forward(self, left, right, iters=20, memory_states=None):
        b, t, _, h, w = left.shape
        if h % 32 or w % 32:
            raise ValueError(f"H, W must be multiples of 32, got {(h, w)}")
        assert not torch.is_grad_enabled() and not self.training
        frame = left[:, :, :1]
        start = frame[:, :1, :, :1, :1]
        disparity = frame + 1000 * start + 100000 * t
        first = int(start.flatten()[0])
        self.calls.append({"start": first, "len": t, "iters": iters, "memory": memory_states})
        return SimpleNamespace(disparity=disparity, memory_states=("state", first + t))


def _video(num_frames: int, h: int = 20, w: int = 30) -> torch.Tensor:
    return torch.arange(num_frames, dtype=torch.float32).view(-1, 1, 1, 1).expand(num_frames, 3, h, w).clone()


def _design_window_start(t: int, num_frames: int) -> int:
    """Which window DynamicStereo's forward_batch_test takes frame t from
    (kernel 20, stride 10): written independently of window_plan. A clip of exactly 20 frames is
    windowed like a longer one, as in both releases."""
    if num_frames < 20 or t < 15:
        return 0
    last_start = 10 * (num_frames // 10 - 1)  # DynamicStereo's last window of >= 10 frames
    return min(10 * ((t - 5) // 10), last_start)


@pytest.mark.parametrize("num_frames", T_VALUES)
def test_each_frame_from_the_design_window(num_frames):
    model = WindowOracle()
    left = _video(num_frames)
    out = windowed_inference(model, left, left.clone(), kernel_size=20, iters=3)
    assert out.shape == (num_frames, 1, 20, 30)
    for t in range(num_frames):
        value = int(out[t, 0, 0, 0])
        start = _design_window_start(t, num_frames)
        length = min(start + 20, num_frames) - start
        assert value == t + 1000 * start + 100000 * length, (t, value)
    assert all(c["iters"] == 3 for c in model.calls)


@pytest.mark.parametrize("num_frames", T_VALUES)
@pytest.mark.parametrize(
    "kernel,stride", [(20, None), (20, 10), (10, 3), (8, 8), (5, 1), (20, 15), (7, 4), (1, 1)]
)
def test_plan_covers_every_frame_exactly_once(num_frames, kernel, stride):
    plan = window_plan(num_frames, kernel, stride)
    kept = [t for w in plan for t in range(w.keep_start, w.keep_end)]
    assert kept == list(range(num_frames))
    for w in plan:
        assert 0 <= w.start <= w.keep_start < w.keep_end <= w.end <= num_frames
        assert w.end - w.start <= kernel
    assert plan[-1].end == num_frames
    assert all(w.end - w.start == kernel for w in plan[:-1])


def test_plan_matches_design_for_41_frames():
    plan = [(w.start, w.end, w.keep_start, w.keep_end) for w in window_plan(41, 20, 10)]
    assert plan == [(0, 20, 0, 15), (10, 30, 15, 25), (20, 40, 25, 35), (30, 41, 35, 41)]
    # exactly kernel_size frames: two windows as released, one with single_at_kernel (ours)
    assert [(w.start, w.end, w.keep_start, w.keep_end) for w in window_plan(20, 20)] == [(0, 20, 0, 15),
                                                                                       (10, 20, 15, 20)]
    assert [(w.start, w.end) for w in window_plan(20, 20, mode="single_at_kernel")] == [(0, 20)]
    assert [(w.start, w.end) for w in window_plan(19, 20)] == [(0, 19)]
    with pytest.raises(ValueError):
        window_plan(10, 4, 5)
    with pytest.raises(ValueError):
        window_plan(0, 20)
    with pytest.raises(ValueError, match="single_at_kernel"):
        window_plan(30, 20, mode="once")


def _released_plan(num_frames: int, kernel: int, single_pass: bool) -> list[tuple[int, int, int, int]]:
    """The releases' ``forward_batch_test`` windows as (start, end, keep_start, keep_end), written from
    their slicing in words: stride ``s = kernel // 2``; PPMStereo runs a clip shorter than the kernel in
    one pass (``single_pass``), DynamicStereo has no such branch. Otherwise windows start at
    0, s, 2s, ... and hold up to ``kernel`` frames; the first keeps its local frames ``[: -s // 2]``
    (Python's floor division of ``-s``), a later window of at least ``s`` frames ``[s // 2 : -s // 2]``
    when full and ``[s // 2 :]`` when shorter; later windows of fewer than ``s`` frames are dropped."""
    s = kernel // 2
    if single_pass and kernel > num_frames:
        return [(0, num_frames, 0, num_frames)]
    plan = []
    for i in range(0, num_frames, s):
        n = min(i + kernel, num_frames) - i
        local = list(range(n))
        if not plan:
            kept = local[: -s // 2]
        elif n >= s:
            kept = local[s // 2 :] if n < kernel else local[s // 2 : -s // 2]
        else:
            continue
        if kept:
            plan.append((i, i + n, i + kept[0], i + kept[-1] + 1))
    return plan


@pytest.mark.parametrize("kernel", [20, 10, 14, 8, 6])
def test_plan_is_the_releases_for_even_kernels(kernel):
    for num_frames in range(1, 6 * kernel):
        ours = [(w.start, w.end, w.keep_start, w.keep_end) for w in window_plan(num_frames, kernel)]
        assert ours == _released_plan(num_frames, kernel, single_pass=True), (kernel, num_frames)
        if num_frames >= kernel:  # DynamicStereo's plan is the same wherever it keeps every frame
            assert ours == _released_plan(num_frames, kernel, single_pass=False), (kernel, num_frames)


def test_the_releases_plan_fails_where_ours_differs():
    """Odd kernels: the releases keep s + 1 frames of every middle window (frames predicted twice);
    DynamicStereo drops frames of clips shorter than the kernel. Ours keeps every frame once."""
    kept = lambda plan: sum(e - s for _, _, s, e in plan)  # noqa: E731
    assert kept(_released_plan(40, 15, single_pass=True)) > 40
    assert kept(_released_plan(15, 20, single_pass=False)) < 15
    for plan in (window_plan(40, 15), window_plan(15, 20)):
        assert [t for w in plan for t in range(w.keep_start, w.keep_end)] == list(range(plan[-1].end))


def test_padder_round_trip_centred_replicate():
    x = torch.rand(2, 3, 37, 50)
    padder = InputPadder(x.shape, divis_by=32)
    (xp,) = padder.pad(x)
    assert xp.shape == (2, 3, 64, 64)
    assert padder.padding == (7, 7, 13, 14)  # (left, right, top, bottom): extra pixel after
    assert torch.equal(padder.unpad(xp), x)
    assert torch.equal(xp[..., 0, 0], x[..., 0, 0])  # replicated corner
    assert torch.equal(xp[..., 13, :7], x[..., 0, :1].expand(2, 3, 7))
    (same,) = InputPadder((64, 96)).pad(torch.ones(64, 96))
    assert same.shape == (64, 96)


class Identity(nn.Module):
    """Returns channel 1 of the (padded) left view: checks the unpad alignment."""

    def __init__(self) -> None:
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, left, right, iters=20, memory_states=None):
        assert left.shape[-1] % 32 == 0 and left.shape[-2] % 32 == 0
        return SimpleNamespace(disparity=left[:, :, 1:2], memory_states=None)


def test_unpadded_output_is_aligned_with_input():
    left = torch.rand(23, 3, 37, 50) * 255
    out = windowed_inference(Identity(), left, left, kernel_size=20)
    assert torch.equal(out, left[:, 1:2])
    out_bf16 = windowed_inference(Identity(), left[:3], left[:3], amp="bf16")
    assert out_bf16.dtype == torch.float32 and out_bf16.shape == (3, 1, 37, 50)
    with pytest.raises(UserError, match="amp"):
        windowed_inference(Identity(), left[:3], left[:3], amp="int8")


def test_left_right_mismatch_raises_naming_shapes():
    with pytest.raises(ValueError, match=r"\(4, 3, 20, 30\) vs \(4, 3, 20, 31\)"):
        windowed_inference(Identity(), torch.zeros(4, 3, 20, 30), torch.zeros(4, 3, 20, 31))


class StateOracle(nn.Module):
    """Stand-in model that checks what :func:`streaming_inference` carries into each window.

    Channel 0 of the left view holds the global frame index. Its output states say which global
    frames they are about: ``counts[0, t, m] = 1000 * (g_t + 1) + (g_m + 1)`` and
    ``extra["usage"][0, m] = g_m + 1`` for the window's global frames ``g``. An incoming state must
    hold, at every position, either that code for the frame now at that position or 0.
    """

    def __init__(self) -> None:
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(()))
        self.calls: list[dict] = []

    def forward(self, left, right, iters=20, memory_states=None):
        from ppmstereo.memory import MemoryState

        frames = left[0, :, 0, 0, 0].long() + 1  # g + 1 per position
        t = frames.numel()
        code = (1000 * frames[:, None] + frames[None, :]).float()[None]
        usage = frames.float()[None]
        carried = 0
        if memory_states is not None:
            for state in memory_states:
                assert state.counts.shape == (1, t, t) and state.extra["usage"].shape == (1, t)
                kept = state.counts != 0
                assert torch.equal(state.counts[kept], code[kept])  # refers to its own frame
                used = state.extra["usage"] != 0
                assert torch.equal(state.extra["usage"][used], usage[used])
                assert state.iteration == 3 and state.trace == []
                carried = int(used.sum())
        self.calls.append({"start": int(frames[0]) - 1, "len": t, "carried": carried})
        states = [MemoryState(counts=code.clone(), iteration=3, extra={"usage": usage.clone()}, trace=[],
                              extra_frame_axes={"usage": 1})]
        return SimpleNamespace(disparity=left[:, :, :1].clone(), memory_states=states * 3)


@pytest.mark.parametrize(
    "num_frames,kernel,stride,windows,carried",
    [
        (23, 10, None, [(0, 10), (10, 10), (13, 10)], [0, 0, 7]),  # default: no overlap but the last
        (23, 10, 4, [(0, 10), (4, 10), (8, 10), (12, 10), (13, 10)], [0, 6, 6, 6, 9]),
        (4, 10, None, [(0, 4)], [0]),
    ],
)
def test_streaming_carries_states_onto_the_frames_they_came_from(num_frames, kernel, stride, windows, carried):
    model = StateOracle()
    left = _video(num_frames, 32, 32)
    out = streaming_inference(model, left, left, kernel_size=kernel, stride=stride)
    assert [(c["start"], c["len"]) for c in model.calls] == windows
    assert [c["carried"] for c in model.calls] == carried
    assert torch.equal(out[:, 0, 0, 0], torch.arange(num_frames, dtype=torch.float32))  # each frame once


def test_streaming_plan_tiles_every_frame_once():
    for num_frames in T_VALUES:
        for kernel, stride in [(20, None), (10, 3), (8, 8), (5, 1), (1, 1)]:
            plan = streaming_plan(num_frames, kernel, stride)
            kept = [t for w in plan for t in range(w.keep_start, w.keep_end)]
            assert kept == list(range(num_frames))
            assert all(w.end - w.start == min(kernel, num_frames) for w in plan)
    with pytest.raises(ValueError, match="stride"):
        streaming_plan(10, 4, 5)


def test_carry_memory_states_reindexes_and_drops():
    from ppmstereo.memory import MemoryState

    g = torch.arange(5, 10) + 1  # old window holds global frames 5..9
    state = MemoryState(counts=(1000 * g[:, None] + g[None, :]).float()[None], iteration=4,
                        extra={"usage": g.float()[None], "scalar": torch.ones(1)}, trace=None,
                        extra_frame_axes={"usage": 1})
    (new,) = carry_memory_states([state], shift=3, frames=4)  # new window: frames 8..11
    assert new.counts.shape == (1, 4, 4) and new.iteration == 4 and new.trace is None
    assert new.counts[0, 0, 1] == 1000 * 9 + 10  # frame 8 read frame 9: now positions 0 and 1
    assert torch.equal(new.counts[0, 2:], torch.zeros(2, 4)) and torch.equal(new.counts[0, :, 2:], torch.zeros(4, 2))
    assert new.extra["usage"].tolist() == [[9.0, 10.0, 0.0, 0.0]]
    assert torch.equal(new.extra["scalar"], torch.ones(1))
    assert carry_memory_states(None, 3, 4) is None and carry_memory_states([], 3, 4) is None
    bad = MemoryState(counts=state.counts, extra={"odd": torch.zeros(1, 3)}, extra_frame_axes={"odd": 1})
    with pytest.raises(ValueError, match="odd"):
        carry_memory_states([bad], 1, 5)  # declared per frame, but 3 entries for 5 frames
    undeclared = MemoryState(counts=state.counts, extra={"usage": torch.zeros(1, 5)})
    with pytest.raises(ValueError, match="declares no frame axes"):
        carry_memory_states([undeclared], 1, 5)


def test_each_bank_selector_declares_the_frame_axes_of_its_statistics():
    from ppmstereo.memory import RMemSelector, XMemSelector

    for selector in (XMemSelector(2), RMemSelector(2)):
        extra = selector.init_extra(1, 4, torch.device("cpu"))
        assert set(extra) == set(selector.extra_frame_axes)
        assert all(extra[k].dim() - 1 == axes for k, axes in selector.extra_frame_axes.items())


def test_predict_clip_unpads_the_confidence_when_the_model_gives_one():
    from ppmstereo.evaluation.inference import predict_clip

    class WithConfidence(Identity):
        def forward(self, left, right, iters=20, memory_states=None):
            out = super().forward(left, right, iters, memory_states)
            out.confidence = left[:, :, 2:3] / 255.0
            return out

    left = torch.rand(3, 3, 37, 50) * 255
    pred = predict_clip(WithConfidence(), left, left, iters=1)
    assert torch.equal(pred.disparity, left[:, 1:2]) and torch.allclose(pred.confidence, left[:, 2:3] / 255.0)
    assert predict_clip(Identity(), left, left).confidence is None and pred.memory_states is None


def test_real_tiny_model_windowed_and_streaming():
    from pathlib import Path

    from ppmstereo.config import load_config
    from ppmstereo.networks import build_model

    cfg = load_config(str(Path(__file__).resolve().parents[1] / "configs/model/ppmstereo_tiny.yaml"))
    torch.manual_seed(0)
    model = build_model(cfg.model)
    left, right = torch.rand(2, 7, 3, 40, 70).mul(255).unbind(0)
    for out in (
        windowed_inference(model, left, right, kernel_size=4, iters=2),
        streaming_inference(model, left, right, kernel_size=3, iters=2),
    ):
        assert out.shape == (7, 1, 40, 70) and torch.isfinite(out).all()


def test_padder_is_the_releases_for_every_size():
    """The releases pad by ``(((n // 32) + 1) * 32 - n) % 32``, half (floor) before, the rest after."""
    for h in range(1, 200):
        for w in (h, 2 * h + 7):
            pad_h = (((h // 32) + 1) * 32 - h) % 32
            pad_w = (((w // 32) + 1) * 32 - w) % 32
            expected = (pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2)
            assert InputPadder((3, h, w)).padding == expected, (h, w)
