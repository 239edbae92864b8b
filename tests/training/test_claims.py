"""Claims of shared work (real files, real processes): one live holder at a time, a dead holder's claim
taken over, another host's never."""

from __future__ import annotations

import socket
import subprocess

from bag_dynamics_training.claims import claimed, owner, try_claim


def test_a_claim_is_held_once_and_released_after_the_work(tmp_path):
    path = tmp_path / "000.claim"
    with claimed(path) as mine:
        assert mine and path.read_text() == owner()
        assert not try_claim(path)  # held by a live process (this one)
        with claimed(path) as again:
            assert not again
        assert path.is_file()  # a refused claim does not release the holder's
    assert not path.exists()


def test_a_dead_process_claim_is_taken_over_and_another_hosts_is_not(tmp_path):
    gone = subprocess.Popen(["true"])
    gone.wait()
    path = tmp_path / "001.claim"
    path.write_text(f"{socket.gethostname()} {gone.pid}")
    assert try_claim(path) and path.read_text() == owner()
    other = tmp_path / "002.claim"
    other.write_text(f"not-{socket.gethostname()} {gone.pid}")  # its host may know better: left alone
    assert not try_claim(other)
    being_written = tmp_path / "003.claim"
    being_written.write_text("")  # created, owner not written yet
    assert not try_claim(being_written)
