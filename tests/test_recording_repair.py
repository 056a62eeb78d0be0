"""`slim bag repair`: a bag whose recorder was killed opens in rosbags, mcap's make_reader and Rerun."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from slim_core.cli import main
from slim_core.recording import messages
from slim_core.recording import topics as T
from slim_core.recording.bag import BagReader, BagWriter

RERUN = Path(sys.executable).with_name("rerun")


def killed_bag(tmp_path: Path, messages_before_kill: int = 40) -> Path:
    """What SIGKILL leaves: the bag folder as it is on disk after flushed chunks, before close()."""
    live, killed = tmp_path / "live", tmp_path / "killed"
    with BagWriter(live, flush_period_s=3600) as bag:
        for k in range(messages_before_kill):
            bag.write(T.EE_POSE, messages.pose_stamped(k, np.array([0.3 + k * 1e-3, 0.0, 0.4]), np.array([1.0, 0, 0, 0])), k)
            if k % 10 == 9:
                bag.flush()  # a chunk handed to the OS, as the recorder's timer does
        shutil.copytree(live, killed)  # the process dies here: no summary, no footer
    return killed


def test_the_ordinary_readers_refuse_a_killed_bag(tmp_path):
    bag = killed_bag(tmp_path)
    mcap = next(bag.glob("*.mcap"))
    with pytest.raises(Exception):
        with Reader(bag) as reader:
            list(reader.messages())
    with pytest.raises(Exception):
        with mcap.open("rb") as stream:
            make_reader(stream).get_summary()
    assert subprocess.run([str(RERUN), "mcap", "info", str(mcap)], capture_output=True).returncode != 0


def test_a_repaired_bag_opens_everywhere(tmp_path, capsys):
    bag = killed_bag(tmp_path)
    with pytest.raises(ValueError, match="slim bag repair"):  # the error says what to do
        BagReader(bag)
    assert main(["bag", "repair", str(bag)]) == 0
    assert "40 messages rewritten" in capsys.readouterr().out
    mcap = next(bag.glob("*.mcap"))
    assert list(bag.glob("*.mcap.truncated"))  # the cut file is kept

    assert len(BagReader(bag)) == 40 and not BagReader(bag).truncated
    with Reader(bag) as reader:
        assert reader.message_count == 40 and len(list(reader.messages())) == 40
    with mcap.open("rb") as stream:
        mcap_reader = make_reader(stream)
        assert mcap_reader.get_summary().statistics.message_count == 40
        assert sum(1 for _ in mcap_reader.iter_messages()) == 40
    rrd = tmp_path / "repaired.rrd"
    subprocess.run([str(RERUN), "mcap", "convert", str(mcap), "-o", str(rrd)], check=True, capture_output=True)
    assert any(T.EE_POSE in path for path in rr.chunk.RrdReader(rrd).store().schema().entity_paths())


def test_a_complete_bag_needs_no_repair(tmp_path, capsys):
    bag = killed_bag(tmp_path)
    main(["bag", "repair", str(bag)])
    capsys.readouterr()
    assert main(["bag", "repair", str(bag)]) == 1
    assert "nothing to repair" in capsys.readouterr().err
