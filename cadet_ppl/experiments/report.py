"""Shared pieces of experiment reports: the paper's numbers, stats, atomic writes."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import secrets
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cadet_ppl.atomic import write_text_atomic


def paper_reference() -> dict[str, Any]:
    """The paper's reported figures (a copy shipped with the package)."""
    text = resources.files("cadet_ppl").joinpath("data/paper_reference.json").read_text()
    return json.loads(text)


def mean_sd(values: list[float | None]) -> dict[str, float | int | None]:
    """{"mean", "sd", "n"} over the non-None values (sd is the sample sd)."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return {"mean": None, "sd": None, "n": 0}
    return {
        "mean": float(v.mean()),
        "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "n": int(v.size),
    }


def fmt_ms(d: dict[str, Any] | None, digits: int = 1) -> str:
    if not d or d.get("mean") is None:
        return "–"
    return f"{d['mean']:.{digits}f} ± {d['sd']:.{digits}f}"


def fmt_pair(pair: list[float] | None, digits: int = 1) -> str:
    return "–" if not pair else f"{pair[0]:.{digits}f} ± {pair[1]:.{digits}f}"


def wilson_interval(k: float, n: int, z: float = 1.959964) -> tuple[float, float] | None:
    """95 % Wilson score interval of a proportion k / n (None for n = 0)."""
    if n <= 0:
        return None
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k <= 0 else max(0.0, centre - half)
    hi = 1.0 if k >= n else min(1.0, centre + half)
    return lo, hi


def pct_ci(ci: list[float] | tuple[float, float] | None) -> str:
    return "–" if ci is None else f"{100 * ci[0]:.0f}–{100 * ci[1]:.0f} %"


def trials_wall_s(results: list[dict[str, Any]]) -> float:
    """The trials' own wall times (s), summed: what producing these results cost. A
    resume that reruns nothing reports the same (the suite's elapsed time would be ~0),
    and with W workers the elapsed time is about this over W."""
    return float(sum(float(r.get("wall_time_s") or 0.0) for r in results))


def pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def pct_paper(x: float | None) -> str:
    """A paper's percentage as the paper gives it (up to two decimals: 4.25 %, 98 %)."""
    if x is None:
        return "–"
    return f"{100 * x:.2f}".rstrip("0").rstrip(".") + " %"


def as_flag_error(exc: ValueError, flags: dict[str, str]) -> ValueError:
    """``exc`` with a leading ``field=`` renamed to its command-line flag
    (``{"switch_prob": "--switch-prob"}``): a library's error names the parameter,
    a command's must name the flag the user typed."""
    text = str(exc)
    for name, flag in flags.items():
        if text.startswith(f"{name}="):
            return ValueError(flag + text[len(name) :])
    return exc


def check_out_path(
    flag: str, path: str | Path, *, directory: bool = True, staged: bool = False
) -> Path:
    """``path`` as a Path; ``ValueError`` naming ``flag`` unless it can be written.

    Called before any work is done. A ``directory`` output may exist already
    (suites resume from it) but must not be a file, and is then itself the
    folder that must be writable; a file output must not be a directory.
    Otherwise the missing folders above the path must be creatable: the nearest
    existing one is a writable directory. A ``staged`` directory output is built
    in a temporary folder beside it and moved in (``cadet run --out``, ``cadet
    codegen --out``): the folder above it must be writable too, even when the
    directory exists, or the work would be done and then lost.
    """
    if not str(path):
        raise ValueError(f"{flag}: expected a path, got an empty string")
    p = Path(path)
    try:
        return _check_out_path(flag, p, directory, staged)
    except OSError as exc:  # a name too long, a path under /proc, ...
        raise ValueError(f"{flag} {str(p)!r}: cannot be used ({exc.strerror or exc})") from None


def _check_out_path(flag: str, p: Path, directory: bool, staged: bool) -> Path:
    if directory and p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {str(p)!r}: expected a directory path, got an existing file")
    if not directory and p.is_dir():
        raise ValueError(f"{flag} {str(p)!r}: expected a file path, got an existing directory")
    folders = [p.absolute().parent]
    if directory and p.is_dir():
        folders = [p.absolute(), *folders] if staged else [p.absolute()]
    for above in folders:
        while not above.exists():
            above = above.parent
        if not above.is_dir() or not os.access(above, os.W_OK | os.X_OK) or not _can_create(above):
            why = "is not a writable directory"
            if staged and above != p.absolute():
                why += ", and the output is built beside the directory there"
            raise ValueError(f"{flag} {str(p)!r}: cannot be created ({str(above)!r} {why})")
    return p


def _can_create(folder: Path) -> bool:
    """Whether a file can be created in ``folder``: tried, not read from the mode bits
    (os.access says yes to root under /proc and /sys, where creation fails)."""
    probe = folder / f".cadet-write-test.{os.getpid()}.{secrets.token_hex(4)}"
    try:
        probe.open("xb").close()
    except OSError:
        return False
    probe.unlink(missing_ok=True)
    return True


def write_csv_atomic(path: Path, rows: list[dict[str, Any]], columns: list[str]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k) for k in columns})
    write_text_atomic(path, buf.getvalue())
