"""README and docs are executable: every link resolves, every command's files exist, its config
composes and its arguments parse; and no figure of the README was lost when it moved to docs/.

The commands are read from the ```bash blocks of README.md and docs/*.md. Placeholders a user
fills in (PATH, DIR, CKPT, FILE, N, ...) are left out of the config composition; the arguments of
the scripts are parsed as written. ``tests/data/readme_numbers.txt`` lists every number of the
README as it stood before it became a front door (commit d7962ea, 737 lines); each must still
appear in the README or in a page of docs/.
"""

import glob
import re
import shlex
from pathlib import Path

import pytest

from _scripts import load_script
from ppmstereo.cli import parse_config

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PLACEHOLDER = re.compile(r"\b(PATH|DIR|CKPT|FILE|OUT|N|SITE_DIR)\b|\$|<")
ENTRY = {"train.py": "configs/train/synthetic.yaml", "evaluate.py": "configs/eval/synthetic.yaml"}


def _text(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def _commands(path: Path) -> list[list[str]]:
    """Shell commands of the page's ```bash blocks, as token lists (continuations joined)."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", _text(path), flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            tokens = shlex.split(line, comments=True)
            tokens = [t for t in tokens if t not in ("&", "wait")]
            if tokens:
                out.append(tokens)
    return out


def _all_commands() -> list[tuple[str, list[str]]]:
    return [(p.name, c) for p in PAGES for c in _commands(p)]


COMMANDS = _all_commands()


def test_pages_have_commands():
    assert len(COMMANDS) > 40
    assert (ROOT / "docs").is_dir() and len(PAGES) >= 9


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_links_resolve(page):
    for target in re.findall(r"\]\(([^)\s]+)\)", _text(page)):
        if re.match(r"[a-z]+://", target):
            continue
        file, _, anchor = target.partition("#")
        dest = (page.parent / file).resolve() if file else page
        assert dest.exists(), f"{page.name}: link to a missing file {target}"
        if anchor and dest.suffix == ".md":
            slugs = {_slug(h) for h in re.findall(r"^#+ (.+)$", _text(dest), flags=re.M)}
            assert anchor in slugs, f"{page.name}: no heading for #{anchor} in {dest.name}"


def _repo_paths(tokens: list[str]) -> list[str]:
    return [t for t in tokens if re.match(r"(configs|scripts|tests|ppmstereo|docs)/", t) and not PLACEHOLDER.search(t)]


@pytest.mark.parametrize("page,tokens", COMMANDS, ids=[f"{p}:{' '.join(c)[:60]}" for p, c in COMMANDS])
def test_command_files_exist(page, tokens):
    for path in _repo_paths(tokens):
        matches = glob.glob(str(ROOT / path))
        assert matches, f"{page}: {' '.join(tokens)} names {path}, which does not exist"


def _entry(token: str) -> str:
    """train.py / evaluate.py, or train.py for a job script (scripts/slurm/*.sbatch passes the
    arguments after its name to train.py verbatim); '' for anything else."""
    name = Path(token).name
    return "train.py" if name.endswith(".sbatch") else name if name in ENTRY else ""


TRAIN_EVAL = [(p, c) for p, c in COMMANDS if any(_entry(t) for t in c)]


def test_job_script_commands_are_checked():
    assert any(t.endswith(".sbatch") for _, c in TRAIN_EVAL for t in c)


@pytest.mark.parametrize("page,tokens", TRAIN_EVAL, ids=[f"{p}:{' '.join(c)[:60]}" for p, c in TRAIN_EVAL])
def test_train_and_evaluate_configs_compose(page, tokens):
    i = next(i for i, t in enumerate(tokens) if _entry(t))
    args = tokens[i + 1:]
    entry = _entry(tokens[i])
    default = str(ROOT / ENTRY[entry])
    kept = [a for a in args if not PLACEHOLDER.search(a)]
    configs = [args[i + 1] for i, a in enumerate(args) if a == "--config"]  # repeatable, merged in order
    for config in configs:
        assert (ROOT / config).is_file(), f"{page}: no config {config}"
    kept = [a for a in kept if a != "--config" and a not in configs]
    kept = [item for config in configs for item in ("--config", str(ROOT / config))] + kept
    if entry == "train.py":  # train.py's own options (--dry-run, --gpus, --status)
        import train

        cfg, _, _ = parse_config(kept, default, "docs test", add_options=train._options)
    else:
        cfg, _ = parse_config(kept, default, "docs test")
    assert cfg.model is not None


PARSERS = {
    "ablate.py": lambda m, a: m.parse_args(a),
    "bench_released.py": lambda m, a: m.parse_args(a),
    "make_equivalence_grid.py": lambda m, a: m.parse_args(a),
    "inspect_memory.py": lambda m, a: m.parse_args(a),
    "profile_model.py": lambda m, a: m.parse_args(a),
    "measure_step_memory.py": lambda m, a: m.parse_args(a),
    "gpu_check.py": lambda m, a: m.parse_args(a),
    "check_dataset.py": lambda m, a: m.parse_args(a),
    "measure_stop_path.py": lambda m, a: m.parse_args(a),
    "measure_dr_startup.py": lambda m, a: m.parse_args(a),
    "gpu_probe.py": lambda m, a: m.parse_args(a),
    "profile_train_step.py": lambda m, a: m.parse_args(a),
    "convert_checkpoint.py": lambda m, a: m.parse_args(a, m.ARCHS),
}
SCRIPT_CMDS = [(p, c) for p, c in COMMANDS if any(t.startswith(("scripts/", "tools/")) and t.endswith(".py") for t in c)]


@pytest.mark.parametrize("page,tokens", SCRIPT_CMDS, ids=[f"{p}:{' '.join(c)[:60]}" for p, c in SCRIPT_CMDS])
def test_script_arguments_parse(page, tokens):
    i = next(i for i, t in enumerate(tokens) if t.startswith(("scripts/", "tools/")) and t.endswith(".py"))
    script = Path(tokens[i]).name
    assert (ROOT / tokens[i]).is_file(), f"{page}: no script {tokens[i]}"
    args = []
    for t in tokens[i + 1:]:
        args += sorted(glob.glob(str(ROOT / t))) or [t] if "*" in t else [t]
    if script == "demo.py":
        from ppmstereo.demo.app import build_parser

        build_parser().parse_args(args)
    elif script in PARSERS:
        PARSERS[script](load_script(tokens[i], script[:-3] + "_docs"), args)


def _numbers(text: str) -> set[str]:
    return set(re.findall(r"(?<![\w.])\d+(?:\.\d+)?(?:e-?\d+)?", text))


def test_no_figure_of_the_old_readme_was_lost():
    """Every figure of the old README that still holds is still somewhere in the docs (the list
    drops the superseded ones when a page corrects them)."""
    old = set((ROOT / "tests" / "data" / "readme_numbers.txt").read_text().split())
    now = _numbers("\n".join(_text(p) for p in PAGES))
    missing = sorted(old - now, key=lambda s: float(s))
    assert not missing, f"figures of the old README found nowhere now: {missing}"


def test_the_repository_cites_only_what_ships():
    """Code, configs, scripts and tests cite the paper, the release's behaviour or docs/, never
    files or issue numbers that do not ship with the repository."""
    pattern = re.compile(r"DESIGN\.md|STYLE\.md|\.\./shared|\bissues? \d+\b|\(issue\b")
    found = []
    for folder in ("ppmstereo", "configs", "scripts", "tools", "tests", "docs"):
        for path in sorted((ROOT / folder).rglob("*")):
            if path.suffix in (".py", ".yaml", ".md", ".txt") and path.name != "test_docs.py":
                for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                    if pattern.search(line):
                        found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    for path in (ROOT / "README.md", ROOT / "train.py", ROOT / "evaluate.py"):
        found += [f"{path.name}: {line}" for line in _text(path).splitlines() if pattern.search(line)]
    assert not found, "\n".join(found)


def test_the_readme_python_example_runs(tmp_path, capsys):
    """The README's first-screen example, on a tiny model's checkpoint in place of the release's."""
    import torch

    from ppmstereo.checkpoint import save_model_checkpoint
    from ppmstereo.config import load_config
    from ppmstereo.networks import build_model

    block = next(b for b in re.findall(r"```python\n(.*?)```", _text(ROOT / "README.md"), flags=re.S)
                 if "build_model_from_checkpoint" in b)
    assert len(block.strip().splitlines()) <= 10
    cfg = load_config(str(ROOT / "configs/model/ppmstereo_tiny.yaml"), ["model.test_iters=2"])
    path = save_model_checkpoint(tmp_path / "tiny.pt", build_model(cfg.model).state_dict(), cfg)
    released = re.search(r'build_model_from_checkpoint\("([^"]+)"\)', block).group(1)
    code = block.replace(released, str(path)).replace("iters=20", "iters=2")
    exec(compile(code, "README.md", "exec"), {})
    assert capsys.readouterr().out.strip() == str(torch.Size([8, 1, 64, 128]))


def test_external_links_are_well_formed():
    """No network here: every http(s) link of the pages parses, with a host and no spaces."""
    from urllib.parse import urlparse

    links = [(p.name, t) for p in [*PAGES, ROOT / "NOTICE"] for t in re.findall(r"https?://[^\s)>`\]]+", _text(p))]
    assert len(links) > 10
    for page, url in links:
        parsed = urlparse(url)
        assert parsed.scheme in ("http", "https") and "." in parsed.netloc, f"{page}: {url}"
    pages = {page for page, _ in links}
    assert {"README.md", "reproduce.md"} <= pages
