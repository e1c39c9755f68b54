"""Plug-ins reach the commands through ``imports=``: the LRU policy and the folder dataset of
``examples/`` are trained by ``train.py``, evaluated by ``evaluate.py`` (and the demo, ``--imports``)
in a fresh process, and a checkpoint that needs a plug-in the command did not give is one line
naming the file. A loader worker started by ``spawn`` reads a plug-in's dataset. (The one-node job
script resumes such a run on a real Slurm: tests/test_slurm.py.)"""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import _runs
from test_examples import _write_folder_tree

ROOT = Path(__file__).resolve().parents[1]
LRU = ["imports=[examples/lru_policy.py]", "model.memory.policy=lru", "model.memory.k=2",
       "model.memory.options.lru.protect_first=false"]
FOLDERS = ["imports=[examples/folder_dataset.py]"]
EVAL_TINY = ["eval.iters=2", "eval.kernel_size=2", "eval.device=cpu", "eval.baselines=false",
             "data.synthetic.num_test=1", "data.synthetic.eval_frames=3", "data.synthetic.height=32",
             "data.synthetic.width=64"]


def _run(script: str, args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / script), *args], cwd=ROOT, env=_runs.env("2"),
                          capture_output=True, text=True, timeout=timeout)


def _train(tmp_path: Path, name: str, extra: list[str]) -> Path:
    done = _run("train.py", [*_runs.TINY, "train.steps=2", f"run.dir={tmp_path / 'runs'}", f"run.name={name}", *extra])
    assert done.returncode == 0, done.stderr[-3000:]
    return tmp_path / "runs" / name / "checkpoints" / "last.pt"


def test_both_examples_from_the_command_line_train_evaluate_and_are_named_when_missing(tmp_path):
    """One run of the LRU policy on the folder dataset (both plug-ins, one command), evaluated and
    shown by the demo in fresh processes; without ``imports=`` the evaluation is one line."""
    import torch

    _write_folder_tree(tmp_path / "data", frames=4)
    root = f"data.roots.stereo_folders={tmp_path / 'data'}"
    last = _train(tmp_path, "plugins", [*LRU, *FOLDERS, root, "train.num_workers=1",
                                        "data.train=[{name: stereo_folders, split: train, sample_len: 3}]"])
    stored = torch.load(last, map_location="cpu", weights_only=True)["config"]
    assert stored["model"]["memory"]["options"] == {"lru": {"protect_first": False}}
    assert stored["imports"] == [{"name": f"examples/{name}.py", "path": str(ROOT / "examples" / f"{name}.py")}
                                 for name in ("lru_policy", "folder_dataset")]
    out = tmp_path / "eval"
    test = "data.test=[{name: stereo_folders, split: test, sample_len: -1}]"
    done = _run("evaluate.py", [f"checkpoint={last}", "imports=[examples/lru_policy.py,examples/folder_dataset.py]",
                                root, test, *EVAL_TINY, f"eval.output_dir={out}"])
    assert done.returncode == 0, done.stderr[-3000:]
    saved = json.loads((out / "result_eval.json").read_text())
    assert saved["num_sequences"] == 1 and saved["num_frames"] == 4
    done = _run("evaluate.py", [f"checkpoint={last}", *EVAL_TINY, f"eval.output_dir={tmp_path / 'eval2'}"])
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "model.memory.policy must be one of" in lines[0] and "got 'lru'" in lines[0]
    assert f"add imports=[{ROOT / 'examples' / 'lru_policy.py'},{ROOT / 'examples' / 'folder_dataset.py'}]" in lines[0]
    demo = ["--checkpoint", str(last), "--no-video", "--no-progress", "--synthetic-frames", "3", "--iters", "2"]
    plugins = ["--imports", "examples/lru_policy.py", "examples/folder_dataset.py"]
    done = _run("scripts/demo.py", [*demo, *plugins, "--out", str(tmp_path / "demo")])
    assert done.returncode == 0 and (tmp_path / "demo").is_dir(), done.stderr[-3000:]


def test_a_spawned_loader_worker_reads_a_plug_ins_dataset(tmp_path):
    _write_folder_tree(tmp_path / "data", frames=3)
    code = textwrap.dedent(f"""
        import torch
        from torch.utils.data import DataLoader
        from ppmstereo.config import load_config
        from ppmstereo.data import build_dataset, collate_stereo
        from ppmstereo.data.workers import loader_worker_init

        if __name__ == "__main__":
            cfg = load_config(None, ["imports=[examples/folder_dataset.py]",
                                     "data.roots.stereo_folders={tmp_path / 'data'}",
                                     "data.test=[{{name: stereo_folders, split: test, sample_len: 3}}]"])
            ds = build_dataset(cfg.data, "test")
            loader = DataLoader(ds, batch_size=1, num_workers=1, multiprocessing_context="spawn",
                                collate_fn=collate_stereo, worker_init_fn=loader_worker_init([], cfg.imports))
            batch = next(iter(loader))
            print("shape", tuple(batch.disparity.shape))
    """)
    script = tmp_path / "spawn_check.py"
    script.write_text(code)
    done = subprocess.run([sys.executable, str(script)], cwd=ROOT, env=_runs.env(), capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "shape (1, 3, 1, 32, 64)" in done.stdout, done.stdout
