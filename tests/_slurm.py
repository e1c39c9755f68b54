"""A private one-node Slurm for the tests: Debian's slurmctld, slurmd and munge, on free ports.

Its ``slurm.conf`` lives in a temporary directory and reaches every Slurm command through
``SLURM_CONF`` (``/etc/slurm/slurm.conf`` is never read or written), with its own state, spool,
pid and log files, so another Slurm on the machine is not touched. munged is reused if one
answers with the machine's key, else started as user ``munge`` and stopped afterwards, by pid.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Optional

DAEMONS = ("slurmctld", "slurmd", "munged", "sbatch", "scontrol", "sacct", "scancel")
MUNGE_SOCKET = Path("/run/munge/munge.socket.2")


def missing_reason() -> Optional[str]:
    """Why the Slurm tests cannot run here, or None."""
    if os.geteuid() != 0:
        return "the one-node Slurm runs its daemons as root"
    absent = [d for d in DAEMONS if shutil.which(d) is None and not Path(f"/usr/sbin/{d}").exists()]
    if absent:
        return f"not installed: {absent} (apt-get install slurmd slurmctld slurm-client munge)"
    return None


def _free_ports(count: int) -> list[int]:
    sockets, ports = [], []
    for _ in range(count):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        sockets.append(s)
        ports.append(s.getsockname()[1])
    for s in sockets:
        s.close()
    return ports


def _node_line() -> str:
    """``slurmd -C``'s NodeName line (this machine's CPUs and memory), on the loopback address."""
    out = subprocess.run(["slurmd", "-C"], capture_output=True, text=True, check=True).stdout
    line = next(line for line in out.splitlines() if line.startswith("NodeName="))
    return f"{line} NodeAddr=127.0.0.1 State=UNKNOWN"


def _munge_works() -> bool:
    if not MUNGE_SOCKET.exists():
        return False
    cred = subprocess.run(["munge", "-n"], capture_output=True)
    if cred.returncode != 0:
        return False
    return subprocess.run(["unmunge"], input=cred.stdout, capture_output=True).returncode == 0


class Slurm:
    """Start with :meth:`start`, stop with :meth:`stop`; :attr:`env` reaches this cluster."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.conf = self.root / "slurm.conf"
        self.node = subprocess.run(["hostname", "-s"], capture_output=True, text=True).stdout.strip()
        self.env = {**os.environ, "SLURM_CONF": str(self.conf)}
        self._munged_pid: Optional[int] = None

    def write_conf(self) -> None:
        ctld, slurmd = _free_ports(2)
        d = self.root
        for sub in ("state", "spool"):
            (d / sub).mkdir(parents=True, exist_ok=True)
        self.conf.write_text("\n".join([
            "ClusterName=ppmtest",
            f"SlurmctldHost={self.node}(127.0.0.1)",
            f"SlurmctldPort={ctld}", f"SlurmdPort={slurmd}",
            "SlurmUser=root", "SlurmdUser=root",
            "AuthType=auth/munge", "CredType=cred/munge",
            "AuthInfo=cred_expire=5",  # a requeued job is eligible again after cred_expire + 1 s
            f"StateSaveLocation={d / 'state'}", f"SlurmdSpoolDir={d / 'spool'}",
            f"SlurmctldPidFile={d / 'slurmctld.pid'}", f"SlurmdPidFile={d / 'slurmd.pid'}",
            f"SlurmctldLogFile={d / 'slurmctld.log'}", f"SlurmdLogFile={d / 'slurmd.log'}",
            "SlurmctldDebug=info", "SlurmdDebug=info",
            "ProctrackType=proctrack/linuxproc", "TaskPlugin=task/none",
            "JobAcctGatherType=jobacct_gather/none", "AccountingStorageType=accounting_storage/none",
            "JobCompType=jobcomp/none", "MpiDefault=none",
            "SchedulerType=sched/builtin", "SchedulerParameters=sched_interval=1",
            "SelectType=select/cons_tres", "SelectTypeParameters=CR_CPU",
            "ReturnToService=2", "MinJobAge=3600", "KillWait=30", "InactiveLimit=0",
            "SlurmctldTimeout=30", "SlurmdTimeout=60", "MessageTimeout=20",
            _node_line(),
            f"PartitionName=test Nodes={self.node} Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO",
            "",
        ]))

    def start(self) -> None:
        self.write_conf()
        self._start_munge()
        subprocess.run(["slurmctld", "-i", "-f", str(self.conf)], env=self.env, check=True)
        subprocess.run(["slurmd", "-f", str(self.conf), "-N", self.node], env=self.env, check=True)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            state = self.scontrol("show", "node", self.node, check=False)
            if "State=IDLE" in state:
                return
            time.sleep(0.5)
        raise RuntimeError(f"the test Slurm's node never became idle:\n{state}\n{self.logs()}")

    def _start_munge(self) -> None:
        if _munge_works():
            return
        for sub, mode in (("/run/munge", 0o755), ("/var/lib/munge", 0o700), ("/var/log/munge", 0o700)):
            Path(sub).mkdir(parents=True, exist_ok=True)
            shutil.chown(sub, "munge", "munge")
            os.chmod(sub, mode)
        subprocess.run(["runuser", "-u", "munge", "--", "munged"], check=True)
        pid_file = Path("/run/munge/munged.pid")
        deadline = time.monotonic() + 20
        while not _munge_works():
            if time.monotonic() > deadline:
                raise RuntimeError("munged did not answer")
            time.sleep(0.2)
        self._munged_pid = int(pid_file.read_text()) if pid_file.exists() else None

    def stop(self) -> None:
        for name in ("slurmd.pid", "slurmctld.pid"):
            self._kill_pid_file(self.root / name)
        if self._munged_pid is not None:
            _kill(self._munged_pid)

    @staticmethod
    def _kill_pid_file(path: Path) -> None:
        try:
            _kill(int(path.read_text()))
        except (OSError, ValueError):
            pass

    def scontrol(self, *args: str, check: bool = True) -> str:
        done = subprocess.run(["scontrol", *args], env=self.env, capture_output=True, text=True)
        if check and done.returncode != 0:
            raise RuntimeError(f"scontrol {' '.join(args)}: {done.stderr}")
        return done.stdout + done.stderr

    def sbatch(self, *args: str, cwd: Path, env: Optional[dict] = None) -> int:
        done = subprocess.run(["sbatch", "--parsable", *args], env={**self.env, **(env or {})},
                              cwd=cwd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"sbatch {' '.join(args)}: {done.stderr}")
        return int(done.stdout.strip().split(";")[0])

    def job(self, job_id: int) -> dict[str, str]:
        """``scontrol show job``'s fields (the job stays readable for ``MinJobAge``)."""
        text = self.scontrol("show", "job", "-o", str(job_id))
        fields = {}
        for item in text.split():
            key, _, value = item.partition("=")
            fields[key] = value
        return fields

    def wait_for(self, job_id: int, states: tuple[str, ...], timeout: float) -> dict[str, str]:
        """Poll until the job is in one of ``states`` (and not requeued again); its fields."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            fields = self.job(job_id)
            if fields.get("JobState") in states:
                return fields
            time.sleep(1)
        raise TimeoutError(f"job {job_id} not in {states} after {timeout} s: {fields}\n{self.logs()}")

    def logs(self, tail: int = 40) -> str:
        out = []
        for name in ("slurmctld.log", "slurmd.log"):
            path = self.root / name
            if path.exists():
                out.append(f"--- {name}\n" + "\n".join(path.read_text().splitlines()[-tail:]))
        return "\n".join(out)


def _kill(pid: int, grace: float = 10.0) -> None:
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
