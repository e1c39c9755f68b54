"""status.json: atomic records, the one-line form job scripts read, and a reader without torch."""

import subprocess
import sys
from pathlib import Path

import pytest

from ppmstereo.run_status import read_status, status_line, write_status

REPO = Path(__file__).resolve().parents[1]


def test_write_read_and_line(tmp_path, monkeypatch):
    run = tmp_path / "a run with spaces"
    run.mkdir()
    assert read_status(run) is None
    assert status_line(run) == f"none 0 0 - 0 {run.resolve() / 'status.json'}"
    monkeypatch.setenv("SLURM_JOB_ID", "77")
    monkeypatch.setenv("SLURM_RESTART_COUNT", "2")
    write_status(run, "stopped", 12, 100, signal="SIGUSR1")
    record = read_status(run)
    assert record["state"] == "stopped" and record["step"] == 12 and record["signal"] == "SIGUSR1"
    assert record["job_id"] == "77" and record["restart"] == 2
    assert status_line(run).startswith("stopped 12 100 77 2 ")
    assert [p.name for p in run.iterdir()] == ["status.json"]  # no temporary file left


def test_bad_state_and_corrupt_file_are_named(tmp_path):
    with pytest.raises(ValueError, match="one of"):
        write_status(tmp_path, "paused", 0, 1)
    (tmp_path / "status.json").write_text("{trunc")
    with pytest.raises(ValueError, match=str(tmp_path / "status.json")):
        read_status(tmp_path)


def test_the_script_form_imports_no_torch(tmp_path):
    write_status(tmp_path, "running", 3, 9)
    code = ("import runpy, sys; sys.argv = ['run_status.py', sys.argv[1]]; "
            "runpy.run_path(%r, run_name='__main__'); "
            "print('torch' in sys.modules, 'ppmstereo' in sys.modules)") % str(REPO / "ppmstereo" / "run_status.py")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    line, flags = done.stdout.strip().splitlines()
    assert line.startswith("running 3 9 ") and flags == "False False"
