"""Checkpoint files: checksummed, clear errors for damaged ones, no temp files left behind."""
import errno
import os
import signal
import subprocess
import sys
import textwrap

import pytest
import torch

from magicgnn.rl import checkpoint as C
from magicgnn.rl.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

torch.set_num_threads(1)


def payload():
    return {"update": 3, "model": {"w": torch.arange(4096, dtype=torch.float32)}, "names": ["a", 1.5]}


def test_round_trip_strips_the_checksum(tmp_path):
    save_checkpoint(tmp_path / "ck.pt", payload())
    ck = load_checkpoint(tmp_path / "ck.pt")
    assert set(ck) == {"update", "model", "names"}
    assert torch.equal(ck["model"]["w"], payload()["model"]["w"])


def test_a_checkpoint_without_checksum_still_loads(tmp_path):
    torch.save(payload(), tmp_path / "old.pt")  # written before checksums existed
    assert load_checkpoint(tmp_path / "old.pt")["update"] == 3


def test_flipped_bytes_in_the_weights_are_detected(tmp_path):
    path = tmp_path / "ck.pt"
    save_checkpoint(path, payload())
    data = bytearray(path.read_bytes())
    at = bytes(data).find(torch.arange(4096, dtype=torch.float32).numpy().tobytes()[4000:4016])
    assert at > 0
    data[at + 3] ^= 0xFF  # one float of the weights, inside the zip's stored (uncompressed) data
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="corrupt.*checksum"):
        load_checkpoint(path)


@pytest.mark.parametrize("keep", [0, 0.5])
def test_truncated_or_empty_checkpoints_give_a_clear_error(tmp_path, keep):
    path = tmp_path / "ck.pt"
    save_checkpoint(path, payload())
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(CheckpointError, match="empty|truncated") as err:
        load_checkpoint(path)
    assert str(path) in str(err.value)


def test_a_full_disk_names_the_file_and_the_free_space(tmp_path, monkeypatch):
    path = tmp_path / "ck.pt"
    save_checkpoint(path, payload())

    def full(name, data):
        with open(name, "wb") as f:
            f.write(data[:10])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(C, "_write_file", full)
    with pytest.raises(OSError, match=r"could not write .*ck\.pt.*bytes free.*No space left") as err:
        save_checkpoint(path, {"update": 4})
    assert err.value.errno == errno.ENOSPC
    assert load_checkpoint(path)["update"] == 3 and os.listdir(tmp_path) == ["ck.pt"]


def test_a_kill_during_a_save_leaves_a_temp_file_that_the_next_save_removes(tmp_path):
    # the child is SIGKILLed between writing its temporary file and replacing the checkpoint
    path = tmp_path / "ck.pt"
    child = textwrap.dedent(f"""
        import os, signal, torch
        from magicgnn.rl.checkpoint import save_checkpoint
        save_checkpoint({str(path)!r}, {{"update": 1}})
        os.fsync = lambda fd: os.kill(os.getpid(), signal.SIGKILL)
        save_checkpoint({str(path)!r}, {{"update": 2, "w": torch.zeros(10000)}})
    """)
    proc = subprocess.run([sys.executable, "-c", child], env={**os.environ, "OMP_NUM_THREADS": "1"},
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    stale = [n for n in os.listdir(tmp_path) if n != "ck.pt"]
    assert len(stale) == 1 and stale[0].startswith("ck.pt.tmp")
    assert load_checkpoint(path)["update"] == 1  # the kill left the old checkpoint intact
    save_checkpoint(path, {"update": 3})
    assert os.listdir(tmp_path) == ["ck.pt"]


def test_a_running_writers_temp_file_is_kept(tmp_path):
    mine = tmp_path / f"ck.pt.tmp{os.getppid()}"  # a live process (our parent)
    mine.write_bytes(b"in progress")
    save_checkpoint(tmp_path / "ck.pt", {"update": 1})
    assert mine.exists()
