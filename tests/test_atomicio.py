"""atomicio: a failed write leaves the old file; the new one appears whole; locks exclude."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from atomicio.files import LockBusy, atomic_path, atomic_write_text, locked


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "summary.json"
    atomic_write_text(target, "old\n")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("disk full")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_the_new_file_replaces_the_old_with_the_usual_mode(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two"
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask


def test_a_lock_excludes_another_process_and_dies_with_its_holder(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from atomicio.files import locked
        with locked({str(tmp_path)!r}, "the folder"):
            print("held", flush=True)
            time.sleep(30)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(LockBusy, match="the folder is in use by another process"), locked(tmp_path, "the folder"):
            pass
    finally:
        holder.kill()
        holder.wait()
    with locked(tmp_path, "the folder", wait_s=5.0):  # the kill released it
        pass
