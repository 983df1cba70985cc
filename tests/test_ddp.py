"""``svs train`` under torchrun: 2 CPU processes with gloo keep identical replicas."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from svs_model.train.loop import HASH_DIR_ENV


@pytest.mark.slow
def test_two_process_gloo_replicas_stay_identical(tmp_path):
    from test_train import write_fake_kitti2015

    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.is_file():
        torchrun = shutil.which("torchrun")
    if torchrun is None:
        pytest.skip("torchrun not installed")
    data = write_fake_kitti2015(tmp_path / "kitti", 4)
    hashes = tmp_path / "hashes"
    env = {**os.environ, "OMP_NUM_THREADS": "1", HASH_DIR_ENV: str(hashes)}
    cmd = [str(torchrun), "--standalone", "--nproc_per_node", "2", "-m", "svs_model.cli.main", "train", "smn",
           "--preset", "tiny", "--data", "kitti2015", "--root", str(data), "--steps", "3", "--batch-size", "1",
           "--device", "cpu", "--workers", "0", "--no-progress", "--out", str(tmp_path / "out")]
    r = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    ranks = [json.loads((hashes / f"rank{i}.json").read_text()) for i in range(2)]
    assert ranks[0]["step"] == ranks[1]["step"] == 3
    assert ranks[0]["sha256"] == ranks[1]["sha256"]
    info = json.loads((tmp_path / "out" / "tiny-smn" / "config.json").read_text())
    assert info["world_size"] == 2 and info["step"] == 3
    # rank 0 alone wrote the state: one checkpoint folder, no per-rank copies
    # rank 0 writes everything (the lock against a second training in the folder included)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".train.lock", "history.json", "last", "tiny-smn"]
