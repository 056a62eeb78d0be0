"""`slim demo` on Ctrl-C: one line, exit code 130, and a bag that is closed, not cut.

Its own module, with no heavy imports in the pytest process that starts the child."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def test_demo_ctrl_c_prints_one_line_and_exits_130(tmp_path):
    out = tmp_path / "demo"
    # A terminal's Ctrl-C: SIGINT handled as by default (a shell that runs the suite may ignore it,
    # and children inherit that).
    demo = subprocess.Popen([sys.executable, "-m", "slim_core.cli", "demo", "--out", str(out), "--skills", "50"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not (out / "bag").is_dir() and time.monotonic() < deadline:  # recording has begun
        time.sleep(0.1)
    time.sleep(0.5)
    demo.send_signal(signal.SIGINT)
    _, err = demo.communicate(timeout=120)
    assert demo.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "slim demo: interrupted; what was recorded is in" in err.strip().splitlines()[-1]
    from slim_core.recording.bag import BagReader

    assert not BagReader(out / "bag").truncated  # closed on the way out: readable as it is


def test_an_interrupted_command_exits_130_even_when_cpython_saw_the_interrupt_cross_c_code(tmp_path):
    # A KeyboardInterrupt that escapes code run by PyRun_* (as C extensions run it) arms CPython to
    # re-raise SIGINT at exit: `python -m` then died of SIGINT (-2) after the command had returned 130.
    (tmp_path / "interrupted_command.py").write_text(
        "import ctypes\n"
        "from slim_core import cli\n"
        "ctypes.pythonapi.PyRun_SimpleString(b'raise KeyboardInterrupt')\n"
        "cli.main = lambda: cli.INTERRUPTED\n"
        "cli.run()\n")
    done = subprocess.run([sys.executable, "-m", "interrupted_command"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=60, env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    assert done.returncode == 130, done.stderr
