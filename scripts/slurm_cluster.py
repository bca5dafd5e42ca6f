#!/usr/bin/env python3
"""A throwaway single-node SLURM cluster on this machine, for the tests of the cluster path.

    eval "$(python scripts/slurm_cluster.py start DIR)"   # exports SLURM_CONF and PATH for its clients
    sinfo; snakemake --profile workflow/profiles/slurm ...  # any SLURM client, Snakemake's executor
    python scripts/slurm_cluster.py stop DIR

Everything lives in DIR: the config (slurm.conf, gres.conf), a fresh munge key, the daemons' state,
spool, sockets, PID files and logs. munged, slurmctld and slurmd listen on loopback only, on ports
picked free at start, and are stopped by their PIDs, so nothing of the machine's own SLURM or munge
(if any) is touched. Needs root (the daemons run as root, the jobs too) and Debian's slurmctld,
slurmd, slurm-client and munge (``bash scripts/system-deps.sh slurm`` installs them).

The node: this host, 127.0.0.1, with the CPUs and memory a GPU node of the real profile
(workflow/profiles/slurm) offers a training job (8 CPUs, 32 GiB: the profile asks 32000 MB, the launcher 32 GB; declared with slurmd's
``config_overrides``, as this machine has fewer), and a GRES ``gpu:2`` with no GPU behind it (two character devices stand in):
a job that asks ``--gpus=1``, as the profile's train and evaluate rules do, is scheduled and runs on
the CPU (torch finds no CUDA). That is what the cluster tests exercise: the profile's requests as
written, not a GPU.
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

DAEMONS = ("slurmd", "slurmctld", "munged")  # stopped in this order
PACKAGES = {"munged": "munge", "slurmctld": "slurmctld", "slurmd": "slurmd", "sbatch": "slurm-client"}
NODE = {"cpus": 8, "memory_mb": 32768, "gpus": 2}
CLIENTS = ("sbatch", "srun", "squeue", "scancel", "sinfo", "scontrol", "sacct")
STAND_INS = ("/dev/null", "/dev/zero")  # the "GPUs" of gres.conf


class ClusterError(RuntimeError):
    pass


def unavailable() -> str | None:
    """Why no test cluster can start here, or None."""
    if os.geteuid() != 0:
        return "the test SLURM cluster runs its daemons as root (this is not root)"
    missing = [pkg for exe, pkg in PACKAGES.items() if shutil.which(exe) is None and not Path(f"/usr/sbin/{exe}").exists()]
    if missing:
        return f"Debian packages {' '.join(missing)} are missing (bash scripts/system-deps.sh slurm)"
    return None


def _exe(name: str) -> str:
    return shutil.which(name) or f"/usr/sbin/{name}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_config(d: Path) -> Path:
    """DIR's slurm.conf, gres.conf and munge key; returns slurm.conf."""
    host = socket.gethostname().split(".")[0]
    for sub in ("state", "spool", "run", "log"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    d.chmod(0o700)
    key = d / "munge.key"
    key.write_bytes(secrets.token_bytes(1024))
    key.chmod(0o400)
    conf = d / "slurm.conf"
    conf.write_text(f"""\
# written by scripts/slurm_cluster.py: a throwaway one-node cluster, loopback only
ClusterName=eegexp-test
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={_free_port()}
SlurmdPort={_free_port()}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={d}/run/munge.sock
StateSaveLocation={d}/state
SlurmdSpoolDir={d}/spool
SlurmctldPidFile={d}/run/slurmctld.pid
SlurmdPidFile={d}/run/slurmd.pid
SlurmctldLogFile={d}/log/slurmctld.log
SlurmdLogFile={d}/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
GresTypes=gpu
MpiDefault=none
ReturnToService=2
SlurmdParameters=config_overrides
KillWait=5
MinJobAge=600
InactiveLimit=0
NodeName={host} NodeAddr=127.0.0.1 CPUs={NODE["cpus"]} RealMemory={NODE["memory_mb"]} Gres=gpu:{NODE["gpus"]} State=UNKNOWN
PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP
""")
    # slurmd counts a GPU per device file; character devices that every machine has stand in for them
    # (nothing opens them: no cgroup constraint, and torch finds no CUDA either way)
    # Snakemake's job step runs `srun` inside each job with every SLURM_* variable but the job's
    # identity removed (it expects the site's config in /etc/slurm), SLURM_CONF too: the cluster's
    # clients, first on PATH (env_of), set it themselves
    bindir = d / "bin"
    bindir.mkdir(exist_ok=True)
    for client in CLIENTS:
        w = bindir / client
        w.write_text(f"#!/bin/sh\nSLURM_CONF={conf} exec {_exe(client)} \"$@\"\n")
        w.chmod(0o755)
    (d / "gres.conf").write_text("".join(f"NodeName={host} Name=gpu File={dev}\n" for dev in STAND_INS[: NODE["gpus"]]))
    return conf


def env_of(d: Path) -> dict[str, str]:
    """The environment SLURM clients need for this cluster (its config; its client wrappers first on PATH)."""
    d = Path(d)
    return {**os.environ, "SLURM_CONF": str(d / "slurm.conf"), "PATH": f"{d / 'bin'}{os.pathsep}{os.environ['PATH']}"}


def _pid(d: Path, daemon: str) -> int | None:
    try:
        return int((d / "run" / f"{daemon}.pid").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie child of this process counts as gone
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state != "Z"
    except OSError:
        return False


def _wait_for(what: str, check, timeout: float, d: Path) -> None:
    """Poll ``check()`` until true; the timeout only bounds a daemon that never comes up."""
    end = time.monotonic() + timeout
    while not check():
        if time.monotonic() > end:
            logs = "\n".join(f"--- {p.name}\n" + p.read_text()[-1500:] for p in sorted((d / "log").glob("*.log")))
            raise ClusterError(f"test SLURM cluster in {d}: {what} not reached in {timeout:.0f} s\n{logs}")
        time.sleep(0.1)


def _run(cmd: list[str], d: Path) -> str:
    r = subprocess.run(cmd, env=env_of(d), capture_output=True, text=True)
    if r.returncode != 0:
        raise ClusterError(f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr.strip()}")
    return r.stdout


def node_state(d: Path) -> str:
    r = subprocess.run([_exe("sinfo"), "-h", "-N", "-o", "%t"], env=env_of(d), capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 else ""


def start(d: Path, timeout: float = 120.0) -> Path:
    """Start munged, slurmctld and slurmd for DIR; returns slurm.conf once the node is idle."""
    why = unavailable()
    if why:
        raise ClusterError(why)
    d = Path(d).resolve()
    conf = write_config(d)
    run = d / "run"
    subprocess.run([_exe("munged"), "--force", f"--key-file={d / 'munge.key'}", f"--socket={run / 'munge.sock'}",
                    f"--pid-file={run / 'munged.pid'}", f"--log-file={d / 'log' / 'munged.log'}",
                    f"--seed-file={d / 'state' / 'munge.seed'}"], check=True, capture_output=True)
    _wait_for("munged's socket", lambda: (run / "munge.sock").exists(), timeout, d)
    env = env_of(d)
    subprocess.run([_exe("slurmctld"), "-f", str(conf), "-i"], env=env, check=True, capture_output=True)
    _wait_for("slurmctld", lambda: _pid(d, "slurmctld") is not None, timeout, d)
    subprocess.run([_exe("slurmd"), "-f", str(conf)], env=env, check=True, capture_output=True)
    _wait_for("an idle node", lambda: node_state(d) == "idle", timeout, d)
    return conf


def stop(d: Path, timeout: float = 60.0) -> None:
    """Cancel every job, stop the daemons by PID and wait until they are gone."""
    d = Path(d).resolve()
    if _pid(d, "slurmctld"):
        subprocess.run([_exe("scancel"), "--full", "--user=root"], env=env_of(d), capture_output=True)
    for daemon in DAEMONS:
        pid = _pid(d, daemon)
        if pid is None or not _alive(pid):
            continue
        os.kill(pid, signal.SIGTERM)
        end = time.monotonic() + timeout
        while _alive(pid):
            if time.monotonic() > end:
                os.kill(pid, signal.SIGKILL)
            time.sleep(0.1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=["start", "stop"])
    ap.add_argument("dir", type=Path, help="the cluster's folder: config, state, logs")
    a = ap.parse_args(argv)
    try:
        if a.action == "start":
            conf = start(a.dir)
            print(f"export SLURM_CONF={conf} PATH={conf.parent / 'bin'}:$PATH")
        else:
            stop(a.dir)
    except (ClusterError, subprocess.CalledProcessError) as e:
        print(f"slurm_cluster: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
