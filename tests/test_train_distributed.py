"""graspsel train with DistributedDataParallel on two CPU processes (gloo), and exact resume
with the adversarial augmenter."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("cv2")
pytest.importorskip("yaml")

from graspsel.checkpoint import load_checkpoint  # noqa: E402
from tiny_dataset import (  # noqa: E402
    ROOT,
    TINY,
    check_resume_is_exact,
    one_torch_thread,  # noqa: F401 (an autouse fixture: one torch thread per test)
    same_state,
    train_tiny,
    write_tiny_dataset,
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_ddp_two_processes_match_single(tmp_path):
    # Two worker processes given the environment torchrun gives (RANK, WORLD_SIZE,
    # MASTER_ADDR/PORT; the torchrun agent itself would add a third torch import): identical
    # weights on both ranks, and the loss curve of the single-process run with the same global
    # batch. BatchNorm statistics differ (per-rank batches of 2 against one of 4), hence the
    # tolerance.
    data = write_tiny_dataset(tmp_path / "data", n_train=4, n_test=2)
    over = ["train.batch_size=4", "augment.grid_every=0"]
    port = str(_free_port())
    procs = []
    for rank in range(2):
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "python"),
               "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": "2",
               "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": port}
        procs.append(subprocess.Popen(
            [sys.executable, str(ROOT / "tests" / "ddp_worker.py"), str(TINY), str(data),
             str(tmp_path / "ddp"), *over],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    train_tiny(data, tmp_path / "one", *over)  # meanwhile, the single-process run
    for p in procs:
        _, err = p.communicate(timeout=240)
        assert p.returncode == 0, err[-3000:]
    r0 = torch.load(tmp_path / "ddp" / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "ddp" / "rank1.pt", weights_only=True)
    assert same_state(r0, r1)
    assert (tmp_path / "ddp" / "last.pt").is_file()  # rank 0 wrote the run files
    a = [r["train_loss"] for r in load_checkpoint(tmp_path / "ddp" / "last.pt")["history"]]
    b = [r["train_loss"] for r in load_checkpoint(tmp_path / "one" / "last.pt")["history"]]
    assert len(a) == len(b) == 2
    assert a == pytest.approx(b, rel=0.05)
    assert a[0] != b[0]  # really two processes with their own BatchNorm statistics


def test_resume_is_exact_adversarial(tmp_path):
    data = write_tiny_dataset(tmp_path / "data", n_train=4, n_test=2)
    check_resume_is_exact(data, tmp_path, "adversarial")
