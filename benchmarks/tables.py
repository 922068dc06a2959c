"""Formatting helpers for the benchmark report: numbers, medians with [min, max], Markdown tables.

Every renderer of ``reports/benchmarks.md`` goes through these, so that a
missing figure (absent key, ``None`` from the JSON, NaN) is written as "–",
never as "nan", and every median carries its [min, max] the same way.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Mapping, Sequence

__all__ = ["DASH", "md_table", "mmm", "mmm_runs", "mmm_time", "num", "ratio", "seconds", "sig", "yes_no"]

#: what a missing figure is rendered as
DASH = "–"


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def sig(v: float, n: int = 3) -> str:
    """``v`` to ``n`` significant digits, in fixed notation from 1e-3 to 1e6 (9711 → "9710"), else "1.23e-05"."""
    if v == 0:
        return "0"
    v = float(f"{v:.{n - 1}e}")  # rounded first, so that 0.9996 is "1.00", not "1.000"
    e = math.floor(math.log10(abs(v)))
    if -3 <= e < 6:
        digits = n - 1 - e
        return f"{round(v, digits):.{max(digits, 0)}f}"
    return f"{v:.{n - 1}e}"


def num(x: object, fmt: str | None = None, unit: str = "", scale: float = 1.0) -> str:
    """``x * scale`` with ``unit``: 3 significant digits (:func:`sig`), or the format spec ``fmt``.

    "–" for None, NaN, ±inf or a non-number; a bool is "yes" / "no".
    """
    if isinstance(x, bool):
        return yes_no(x)
    if not _finite(x):
        return DASH
    v = x if scale == 1.0 else x * scale  # type: ignore[operator]
    if fmt is None:
        if isinstance(v, int) and abs(v) < 10**6:  # a count: every digit
            return f"{v}{unit}"
        return f"{sig(float(v))}{unit}"
    if fmt == "d":
        v = round(v)
    return f"{v:{fmt}}{unit}"


def _time_unit(v: float) -> tuple[float, str]:
    """(factor, unit) that writes a duration ``v`` in seconds as s, ms, µs or ns."""
    a = abs(v)
    if a >= 1.0 or a == 0:
        return 1.0, " s"
    if a >= 1e-3:
        return 1e3, " ms"
    if a >= 1e-6:
        return 1e6, " µs"
    return 1e9, " ns"


def mmm(s: Mapping[str, object] | None, scale: float = 1.0, unit: str = " s", fmt: str | None = None) -> str:
    """``{"median", "min", "max"}`` as "median unit [min, max]" (scaled); "–" if the median is missing."""
    if not isinstance(s, Mapping) or not _finite(s.get("median")):
        return DASH
    lo, hi = num(s.get("min"), fmt, scale=scale), num(s.get("max"), fmt, scale=scale)
    spread = "" if lo == hi == num(s["median"], fmt, scale=scale) else f" [{lo}, {hi}]"
    return f"{num(s['median'], fmt, scale=scale)}{unit}{spread}"


def mmm_time(s: Mapping[str, object] | None, scale: float = 1.0) -> str:
    """A duration's median [min, max] (``s`` in seconds / ``scale``) in the unit that suits its median."""
    if not isinstance(s, Mapping) or not _finite(s.get("median")):
        return DASH
    factor, unit = _time_unit(float(s["median"]) / scale)  # type: ignore[arg-type]
    return mmm(s, factor / scale, unit)


def _stats(runs: Iterable[object] | None) -> dict[str, float] | None:
    xs = [float(x) for x in (runs or []) if _finite(x)]  # type: ignore[arg-type]
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)} if xs else None


def mmm_runs(runs: Iterable[object] | None, scale: float = 1.0, unit: str = " s", fmt: str | None = None) -> str:
    """The median [min, max] of a list of per-run figures (non-finite entries dropped); "–" if none.

    ``unit="time"``: the runs are durations in seconds / ``scale``, written in the unit that suits them.
    """
    st = _stats(runs)
    return mmm_time(st, scale) if unit == "time" else mmm(st, scale, unit, fmt)


def seconds(x: object, scale: float = 1.0) -> str:
    """A duration (``x`` in seconds / ``scale``) in s, ms, µs or ns, whichever reads best; "–" if missing."""
    if not _finite(x):
        return DASH
    factor, unit = _time_unit(float(x) / scale)  # type: ignore[arg-type]
    return num(x, unit=unit, scale=factor / scale)


def ratio(a: object, b: object) -> str:
    """``a / b`` as "r×" (3 significant digits); "–" if either is missing or b is zero."""
    if not (_finite(a) and _finite(b)) or b == 0:
        return DASH
    return f"{sig(a / b)}×"  # type: ignore[operator]


def yes_no(x: object) -> str:
    """A flag as "yes" / "no"; "–" if missing."""
    return DASH if x is None else ("yes" if x else "no")


def md_table(header: Sequence[str], rows: Iterable[Sequence[object]], align: Sequence[str] | None = None) -> list[str]:
    """Markdown table lines (tabulate's GitHub format via :func:`symheli.markdown.table`: cells escaped,
    a ``|`` in a cell never starts a column); a cell that is None or empty is written as "–".

    ``align`` is one of "l"/"r" per column (default: first column left, the others right).
    """
    from symheli.markdown import table

    body = []
    for r in rows:
        cells = [DASH if c is None or c == "" else str(c) for c in r]
        if len(cells) != len(header):
            raise ValueError(f"table row has {len(cells)} cells; expected {len(header)} ({list(header)})")
        body.append(cells)
    return table(header, body, align).splitlines()
