"""Atomic output: a failure or a kill never leaves a partial file under the output name."""

import os
import stat
import subprocess
import sys
import textwrap

import pytest

import quatanim
from quatanim.io import jsonio

from helpers import SAMPLES


def test_failed_write_leaves_existing_output_and_no_temporary(tmp_path, monkeypatch):
    out = tmp_path / "out.json"
    out.write_bytes(b"precious")

    def half_then_fail(animation, path, **options):
        with open(path, "wb") as handle:
            handle.write(b'{"format": "quat')
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(jsonio, "write", half_then_fail)
    with pytest.raises(RuntimeError, match="disk on fire"):
        quatanim.save(quatanim.load(SAMPLES / "arm.json"), out)
    assert out.read_bytes() == b"precious"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_killed_process_never_leaves_a_partial_output(tmp_path):
    out = tmp_path / "out.json"
    out.write_bytes(b"precious")
    script = textwrap.dedent(f"""
        import os, signal
        import quatanim
        from quatanim.io import jsonio

        def half_then_die(animation, path, **options):
            with open(path, "wb") as handle:
                handle.write(b'{{"format": "quat')
                handle.flush()
            os.kill(os.getpid(), signal.SIGKILL)

        jsonio.write = half_then_die
        quatanim.save(quatanim.load({str(SAMPLES / 'arm.json')!r}), {str(out)!r})
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True)
    assert proc.returncode == -9
    assert out.read_bytes() == b"precious"
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "out.json"]
    assert all(name.startswith(".out.") and ".tmp" in name for name in leftovers)  # hidden, never the output name


def test_new_output_gets_normal_permissions_and_existing_keeps_its_own(tmp_path):
    anim = quatanim.load(SAMPLES / "arm.json")
    fresh = tmp_path / "fresh.json"
    quatanim.save(anim, fresh)
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o666 & ~umask
    existing = tmp_path / "existing.json"
    existing.write_text("{}")
    existing.chmod(0o640)
    quatanim.save(anim, existing)
    assert stat.S_IMODE(existing.stat().st_mode) == 0o640
