"""cadet_ppl.atomic: the one writer behind every output file."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from cadet_ppl.atomic import atomic_output, write_json_atomic, write_text_atomic


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    out = tmp_path / "f.txt"
    write_text_atomic(out, "old")
    with pytest.raises(RuntimeError), atomic_output(out) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert out.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc")
def test_an_unusable_path_is_named_not_the_hidden_temporary():
    """`--out /proc/x.json` reported '/proc/.x.json.PID.HEX.tmp' (the temporary was
    claimed outside the block that renames the error)."""
    with pytest.raises(OSError) as exc:
        write_text_atomic("/proc/x.json", "{}")
    assert exc.value.filename == "/proc/x.json"


def test_a_symlink_is_followed_and_a_fifo_written_in_place(tmp_path):
    """`--json link.json` replaced the link with a regular file (its target kept the
    old contents), and `--json FIFO` replaced the FIFO."""
    import os
    import threading

    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    write_text_atomic(link, "new")
    assert link.is_symlink() and target.read_text() == "new"
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()))
    reader.start()
    write_text_atomic(fifo, "streamed")
    reader.join(timeout=10)
    assert got == ["streamed"] and fifo.exists() and not fifo.is_file()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc")
def test_check_out_path_refuses_proc_before_any_work():
    """os.access says yes to root under /proc: the bench timed everything, then failed."""
    from cadet_ppl.experiments.report import check_out_path

    with pytest.raises(ValueError, match=r"^--json '/proc/x.json': cannot be created"):
        check_out_path("--json", "/proc/x.json", directory=False)


def test_json_output_is_standard_json_with_non_finite_numbers_as_null(tmp_path):
    """json.dumps wrote NaN / Infinity tokens, which JSON.parse and jq refuse."""
    out = tmp_path / "s.json"
    write_json_atomic(out, {"a": float("nan"), "b": [np.float64(np.inf), 1.5], "c": (-np.inf, "x")})
    text = out.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": [None, "x"]}
