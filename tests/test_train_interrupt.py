"""`slim train` on Ctrl-C: one line saying where the checkpoint is, exit code 130, no traceback.

Its own module, with no heavy imports in the pytest process that starts the child."""

from __future__ import annotations

import signal
import subprocess
import sys
import time


def test_train_ctrl_c_says_where_the_checkpoint_is_and_exits_130(tmp_path):
    run = tmp_path / "run"
    tiny = ["--set", "rollout_steps=16", "--set", "minibatches=2", "--set", "phi_minibatches=2", "--set", "epochs=1"]
    train = subprocess.Popen([sys.executable, "-m", "slim_core.cli", "train", "--config", "slim", "--steps", "100000000",
                              "--n-envs", "4", *tiny, "--checkpoint-every", "1", "--threads", "1", "--out", str(run),
                              "--no-progress"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300
    while not (run / "checkpoint.pt").exists() and train.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)  # the loop is running once the first checkpoint is written
    train.send_signal(signal.SIGINT)
    _, err = train.communicate(timeout=120)
    assert train.returncode == 130, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert "Traceback" not in err and "interrupted at" in last and f"checkpoint {run / 'checkpoint.pt'}" in last
