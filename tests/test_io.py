import pytest

from models.io import atomic_path, write_atomic


def test_write_atomic_replaces_whole_file(tmp_path):
    target = tmp_path / "sub" / "out.json"
    write_atomic(target, b"first")
    write_atomic(target, b"second")
    assert target.read_bytes() == b"second"
    assert [p.name for p in target.parent.iterdir()] == ["out.json"]
    assert target.stat().st_mode & 0o044 == 0o044  # readable by others, like a plain write


def test_failed_write_leaves_nothing_behind(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as temporary:
            temporary.write_bytes(b"half")
            raise RuntimeError("interrupted")
    assert not any(tmp_path.iterdir())


def test_killed_writers_leftover_is_removed_by_the_next_write(tmp_path):
    import signal
    import subprocess
    import sys

    target = tmp_path / "episode.rrd"
    script = ("import sys, time; from models.io import atomic_path\n"
              "with atomic_path(sys.argv[1]) as t:\n"
              "    t.write_bytes(b'half'); print(t, flush=True); time.sleep(60)\n")
    writer = subprocess.Popen([sys.executable, "-c", script, str(target)], stdout=subprocess.PIPE, text=True)
    leftover = writer.stdout.readline().strip()
    writer.send_signal(signal.SIGKILL)
    writer.wait()
    assert [p.name for p in tmp_path.iterdir()] == [leftover.rpartition("/")[2]]
    write_atomic(target, b"whole")
    assert [p.name for p in tmp_path.iterdir()] == ["episode.rrd"]


def test_a_live_writers_temporary_is_left_alone(tmp_path):
    target = tmp_path / "out.bin"
    with atomic_path(target) as temporary:
        temporary.write_bytes(b"in progress")
        write_atomic(tmp_path / "out.bin.other", b"x")  # another target in the same folder
        write_atomic(target, b"someone else")  # the same target, from this live process
        assert temporary.exists()
