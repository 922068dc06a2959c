"""Documented size limits of a run, and an estimate of the memory it needs.

Sizes are validated when a scenario is loaded (:class:`~symheli.scenario.Scenario`,
:class:`~symheli.scenario.ReportSettings`) against the fixed maxima below, so
that a typo such as ``samples = 10000000`` is refused at once instead of
running for ever or dying with ``MemoryError``/``std::bad_alloc``. Before a
command starts working, :func:`check_memory` compares :func:`estimate_memory`
with the memory the machine has available. Every refusal is one line naming
what was asked and the limit. The numbers are documented in docs/reliability.md.
"""

from __future__ import annotations

import os

__all__ = [
    "MAX_EXPRESSION_DEPTH",
    "MAX_EXPRESSION_LENGTH",
    "MAX_INTERVALS",
    "MAX_SAMPLES",
    "MAX_SCENARIO_BYTES",
    "MAX_STEPS",
    "MAX_SWEEP_SAMPLES",
    "SWEEP_ROW_BYTES",
    "MemoryLimitError",
    "available_memory",
    "check_memory",
    "estimate_memory",
]

MAX_STEPS = 5_000_000
"""Largest number of fixed steps of one flight or rollout (duration/dt, horizon/rollout dt)."""

MAX_SAMPLES = 1000
"""Largest number K of report sample times (each costs one to three reference solves)."""

MAX_SWEEP_SAMPLES = 1_000_000
"""Largest number K of samples of one ``symheli sweep`` (``[sweep] samples`` and ``--samples``). The client
holds the rows in memory (:data:`SWEEP_ROW_BYTES` each), checked against the memory available before the run."""

SWEEP_ROW_BYTES = 6_000
"""Client memory per sweep row: a row dict of 56 values takes 2.8 kB (tracemalloc, 20 000 rows), held
twice on a resume (the kept rows and the result)."""

MAX_SCENARIO_BYTES = 1_000_000
"""Largest scenario file (bytes), checked before it is read."""

MAX_INTERVALS = 2000
"""Largest number of collocation mesh intervals of the reference OCP."""

MAX_HORIZON_STEPS = MAX_STEPS // 2
"""Largest horizon/rollout step (the horizon-error estimate rolls out over 2T)."""

MAX_EXPRESSION_LENGTH = 4000
"""Longest reference expression string (characters)."""

MAX_EXPRESSION_DEPTH = 200
"""Deepest nesting of a reference expression (operators, calls, parentheses)."""

# Bytes per stored step of a flight: t, x (12), xc (2), Γ̂ (L), u_e (4), ζ, H_hat, cost, ρ_d (3), ψ_d,
# V_d (6), e (6), δ (6), … — about 40 + L float64 columns, plus the integrator's output buffer (same again).
_FLIGHT_COLUMNS = 40
# Reference OCP: variables per interval n(d+1) + m d with n = 14, m = 4; the KKT matrix and the sparse LDLᵀ
# factor of MUMPS take about this many bytes per variable (measured 13.6 kB at 300 intervals, 17.3 kB at 30,
# peak RSS of one solve with both error estimates; docs/reliability.md), and a solve with error estimates
# holds the problem, its doubled-horizon and its bisected copy (5× the base problem's variables in all).
_BYTES_PER_NLP_VARIABLE = 20_000


class MemoryLimitError(ValueError):
    """A run would need more memory than the machine has available."""


def available_memory() -> int | None:
    """Bytes of memory available now (``MemAvailable`` of /proc/meminfo), or None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def estimate_memory(scenario: object, *, ocp: bool = True, samples: int | None = None) -> int:
    """Rough upper estimate [bytes] of the memory a run of ``scenario`` needs.

    Flight: ``n_steps × (40 + L) × 8 × 2``. Reference OCP (if ``ocp``): the
    number of NLP variables ``N (n (d+1) + m d)`` times
    ``_BYTES_PER_NLP_VARIABLE`` for the base, doubled-horizon and bisected
    problems, plus the stored trajectories of the samples.
    """
    L = 42 if scenario.critic.basis == "paper" else 21  # type: ignore[attr-defined]
    flight = scenario.n_steps * (_FLIGHT_COLUMNS + L) * 8 * 2  # type: ignore[attr-defined]
    if not ocp:
        return int(flight)
    rs = scenario.report  # type: ignore[attr-defined]
    nvar = rs.intervals * (14 * (rs.degree + 1) + 4 * rs.degree)
    nlp = 5 * nvar * _BYTES_PER_NLP_VARIABLE
    K = rs.samples if samples is None else samples
    rollout = round(2 * rs.horizon / 1e-3) * 20 * 8
    return int(flight + nlp + K * 400 * 24 * 8 + rollout)


def check_memory(scenario: object, *, ocp: bool = True, samples: int | None = None) -> None:
    """Refuse (one line) a run whose memory estimate exceeds the memory available now."""
    need = estimate_memory(scenario, ocp=ocp, samples=samples)
    have = available_memory()
    if have is not None and need > have:
        raise MemoryLimitError(
            f"this run needs about {need / 2**30:.2g} GiB of memory (duration/dt = "
            f"{scenario.n_steps} steps"  # type: ignore[attr-defined]
            + (f", {scenario.report.intervals} intervals" if ocp else "")  # type: ignore[attr-defined]
            + f"); only {have / 2**30:.2g} GiB are available"
        )
