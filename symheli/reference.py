"""Reference trajectories ρ_d(t), ψ_d(t) as CasADi expressions of time.

A reference is a desired NED position ρ_d(t) ∈ R³ and heading ψ_d(t). The
tracking controller needs ρ_d and its first four time derivatives (the thrust
dynamic extension makes the position output relative degree four) and ψ_d
with two derivatives; all are obtained by CasADi's differentiation of the one
expression, never typed by hand.

Built-in shapes: :func:`hover`, :func:`circle`, :func:`helix`,
:func:`figure_eight`; :func:`custom` takes user expressions (Python callables
of an SX time symbol, or strings such as ``"2*cos(0.5*t)"`` parsed by a small
safe expression parser, see :func:`parse_expression`).

:meth:`Reference.check_feasible` refuses a reference whose required attitude
(from the differential flatness of position and yaw, see docs/controller.md)
reaches |φ| or |θ| ≥ π/2 − margin on a time grid, or that asks for
a downward acceleration ≥ ḡ (thrust cannot pull down).
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import _validation as v
from .errors import ParameterError, SingularAttitudeError
from .limits import MAX_EXPRESSION_DEPTH, MAX_EXPRESSION_LENGTH

__all__ = [
    "ParametricReference",
    "Reference",
    "circle",
    "custom",
    "figure_eight",
    "helix",
    "hover",
    "parametric_reference",
    "parse_expression",
]

REFERENCE_OUTPUTS = (
    "rho_d",
    "rho_d_dot",
    "rho_d_ddot",
    "rho_d_dddot",
    "rho_d_ddddot",
    "psi_d",
    "psi_d_dot",
    "psi_d_ddot",
)

_FUNCS: dict[str, Callable] = {
    "sin": ca.sin,
    "cos": ca.cos,
    "tan": ca.tan,
    "exp": ca.exp,
    "log": ca.log,
    "sqrt": ca.sqrt,
    "tanh": ca.tanh,
    "sinh": ca.sinh,
    "cosh": ca.cosh,
    "atan": ca.atan,
    "atan2": ca.atan2,
    "fabs": ca.fabs,
    "abs": ca.fabs,
}
_CONSTS = {"pi": math.pi, "e": math.e}
_ARITY = {"atan2": 2}
_BINOPS: dict[type, Callable] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}



def parse_expression(text: str, t: ca.SX, *, name: str = "expression") -> ca.SX:
    """Parse a scalar expression of ``t`` into SX, safely (no ``eval``).

    Allowed: numbers, ``t``, ``pi``, ``e``, + − * / **, unary ±, parentheses
    and the functions sin cos tan exp log sqrt tanh sinh cosh atan atan2 abs.

    Raises
    ------
    ParameterError
        If the text is not a valid expression of that form, if a constant part
        fails (division by zero, overflow, a non-finite value), a function
        gets the wrong number of arguments, or the text is longer than
        :data:`MAX_EXPRESSION_LENGTH` or nested deeper than
        :data:`MAX_EXPRESSION_DEPTH`; the message names ``name`` and the problem.
    """
    if not isinstance(text, str):
        raise ParameterError(f"{name} must be a string expression of t; got {text!r}")
    shown = text if len(text) <= 80 else text[:77] + "..."
    if len(text) > MAX_EXPRESSION_LENGTH:
        raise ParameterError(
            f"{name}: expression is {len(text)} characters long; the limit is {MAX_EXPRESSION_LENGTH}"
        )
    if text.count("(") > MAX_EXPRESSION_DEPTH * 4:
        raise ParameterError(f"{name}: too many parentheses in {shown!r} (more than {MAX_EXPRESSION_DEPTH * 4})")
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ParameterError(f"{name}: cannot parse {shown!r}: {exc.msg}") from None
    except (RecursionError, MemoryError, ValueError):
        raise ParameterError(f"{name}: cannot parse {shown!r}: nested too deeply") from None

    def number(val: float) -> float:
        if not math.isfinite(val):
            raise ParameterError(f"{name}: {shown!r} has a non-finite constant part ({val!r})")
        return val

    def walk(node: ast.AST, depth: int) -> ca.SX | float:
        if depth > MAX_EXPRESSION_DEPTH:
            raise ParameterError(f"{name}: {shown!r} is nested more than {MAX_EXPRESSION_DEPTH} levels deep")
        if isinstance(node, ast.Expression):
            return walk(node.body, depth + 1)
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, (int, float))
            and not isinstance(node.value, bool)
        ):
            try:
                return number(float(node.value))
            except OverflowError:
                raise ParameterError(f"{name}: the constant in {shown!r} is too large") from None
        if isinstance(node, ast.Name):
            if node.id == "t":
                return t
            if node.id in _CONSTS:
                return _CONSTS[node.id]
            raise ParameterError(f"{name}: unknown name {node.id!r} in {shown!r} (only t, pi, e)")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            val = walk(node.operand, depth + 1)
            return -val if isinstance(node.op, ast.USub) else val
        if isinstance(node, ast.BinOp) and isinstance(node.op, tuple(_BINOPS)):
            a, b = walk(node.left, depth + 1), walk(node.right, depth + 1)
            op = _BINOPS[type(node.op)]
            try:
                out = op(a, b)
            except ZeroDivisionError:
                raise ParameterError(f"{name}: division by zero in {shown!r}") from None
            except OverflowError:
                raise ParameterError(f"{name}: {shown!r} overflows (a constant part is too large)") from None
            if isinstance(out, complex):
                raise ParameterError(f"{name}: {shown!r} has a complex constant part (negative base, fractional power)")
            return number(out) if isinstance(out, float) else out
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and not node.keywords:
            fn = _FUNCS.get(node.func.id)
            if fn is None:
                raise ParameterError(
                    f"{name}: unknown function {node.func.id!r} in {shown!r}; allowed: {sorted(_FUNCS)}"
                )
            arity = _ARITY.get(node.func.id, 1)
            if len(node.args) != arity or any(isinstance(a, ast.Starred) for a in node.args):
                plural = "s" if arity > 1 else ""
                raise ParameterError(
                    f"{name}: {node.func.id}() takes {arity} argument{plural}; got {len(node.args)} in {shown!r}"
                )
            args = [walk(a, depth + 1) for a in node.args]
            out = fn(*[ca.SX(a) if not isinstance(a, ca.SX) else a for a in args])
            if all(not isinstance(a, ca.SX) for a in args):  # a constant: fold it, refuse NaN/inf
                val = float(ca.DM(ca.evalf(out)))
                if not math.isfinite(val):
                    raise ParameterError(f"{name}: {node.func.id}() of a constant is not finite in {shown!r}")
                return val
            return out
        raise ParameterError(f"{name}: unsupported syntax {ast.dump(node)[:60]!r} in {shown!r}")

    out = walk(tree, 0)
    return ca.SX(out) if not isinstance(out, ca.SX) else out


@dataclass(frozen=True)
class Reference:
    """A desired trajectory: NED position ρ_d(t) and heading ψ_d(t).

    Parameters
    ----------
    name : str
        Short description (e.g. ``"helix"``).
    rho : callable
        ``rho(t: SX) -> SX`` (3×1) desired position [m], NED (z down).
    psi : callable
        ``psi(t: SX) -> SX`` scalar desired heading [rad].
    spec : dict
        JSON-serialisable description (kind and parameters), for reports.

    Attributes
    ----------
    function : casadi.Function
        ``reference(t) -> (rho_d, rho_d_dot, …, rho_d_ddddot, psi_d, psi_d_dot, psi_d_ddot)``.
    """

    name: str
    rho: Callable[[ca.SX], ca.SX]
    psi: Callable[[ca.SX], ca.SX]
    spec: dict = field(default_factory=dict)
    function: ca.Function = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = ca.SX.sym("t")
        r = ca.SX(self.rho(t))
        if r.shape not in ((3, 1), (1, 3)):
            raise ParameterError(f"reference {self.name!r}: rho(t) must have 3 entries; got shape {r.shape}")
        r = ca.reshape(r, 3, 1)
        s = ca.SX(self.psi(t))
        if s.shape != (1, 1):
            raise ParameterError(f"reference {self.name!r}: psi(t) must be scalar; got shape {s.shape}")
        derivs = [r]
        for _ in range(4):
            derivs.append(ca.jacobian(derivs[-1], t))
        s1 = ca.jacobian(s, t)
        s2 = ca.jacobian(s1, t)
        fun = ca.Function("reference", [t], [*derivs, s, s1, s2], ["t"], list(REFERENCE_OUTPUTS))
        object.__setattr__(self, "function", fun)

    # ------------------------------------------------------------------ numeric
    def evaluate(self, times: np.ndarray) -> dict[str, np.ndarray]:
        """Evaluate all outputs on a time grid (vectorised with ``Function.map``).

        Returns
        -------
        dict
            Output name → array of shape (len(times), 3) or (len(times),).
        """
        times = np.atleast_1d(np.asarray(times, dtype=float))
        fm = self.function.map(len(times))
        outs = fm(times[None, :])
        res = {}
        for k, val in zip(REFERENCE_OUTPUTS, outs, strict=True):
            arr = np.array(val)
            res[k] = arr.T if arr.shape[0] == 3 else arr.reshape(-1)
        return res

    def flat_attitude(self, times: np.ndarray, gravity: float) -> dict[str, np.ndarray]:
        """Attitude and thrust per unit mass required by the reference (flatness).

        The thrust direction is fixed by the acceleration: with thrust along
        −z_b, ρ̈ = ḡ e3 − (ζ/m) R e3, so R e3 = (ḡ e3 − ρ̈_d)/‖ḡ e3 − ρ̈_d‖ and
        ζ/m = ‖ḡ e3 − ρ̈_d‖. Expressed in the heading frame, b = R_z(ψ_d)ᵀ R e3 =
        (cφ sθ, −sφ, cφ cθ), which gives φ_d = −asin(b_y), θ_d = atan2(b_x, b_z).
        """
        ev = self.evaluate(times)
        a = gravity * np.array([0.0, 0.0, 1.0]) - ev["rho_d_ddot"]
        nrm = np.linalg.norm(a, axis=1)
        b3 = a / np.maximum(nrm, 1e-300)[:, None]
        c, s = np.cos(ev["psi_d"]), np.sin(ev["psi_d"])
        bx = c * b3[:, 0] + s * b3[:, 1]
        by = -s * b3[:, 0] + c * b3[:, 1]
        bz = b3[:, 2]
        phi = -np.arcsin(np.clip(by, -1.0, 1.0))
        theta = np.arctan2(bx, bz)
        return {"phi": phi, "theta": theta, "thrust_per_mass": nrm, "bz": bz}

    def check_feasible(
        self, t0: float, t1: float, gravity: float, margin: float = 0.05, n_grid: int = 2001
    ) -> None:
        """Refuse a reference whose required attitude nears the singularity.

        Raises
        ------
        SingularAttitudeError
            With the first time and the angle at which |φ_d| or |θ_d| reaches
            π/2 − margin, or at which the thrust would have to point down.
        """
        times = np.linspace(t0, t1, max(int(n_grid), 2))
        att = self.flat_attitude(times, gravity)
        limit = math.pi / 2 - margin
        if not np.all(np.isfinite(att["phi"]) & np.isfinite(att["theta"])):
            i = int(np.argmax(~(np.isfinite(att["phi"]) & np.isfinite(att["theta"]))))
            raise SingularAttitudeError(
                f"reference {self.name!r}: non-finite required attitude at t={times[i]:.4g} s"
            )
        bad_thrust = (att["bz"] <= math.cos(limit)) | (att["thrust_per_mass"] <= 1e-9)
        bad_any = (np.abs(att["phi"]) >= limit) | (np.abs(att["theta"]) >= limit) | bad_thrust
        if bad_any.any():
            i = int(np.argmax(bad_any))  # the first time, whichever angle
            phi, theta = float(att["phi"][i]), float(att["theta"][i])
            if max(abs(phi), abs(theta)) >= limit and att["thrust_per_mass"][i] > 1e-9:
                label, ang = ("pitch theta", theta) if abs(theta) >= abs(phi) else ("roll phi", phi)
                what = f"{label} = {ang:.4g} rad (|angle| >= pi/2 - {margin:g} = {limit:.4g})"
            elif att["thrust_per_mass"][i] <= 1e-9:
                what = "zero thrust (free fall, the attitude is undetermined)"
            else:
                tilt = math.acos(float(np.clip(att["bz"][i], -1.0, 1.0)))
                what = (
                    f"a thrust tilt of {tilt:.4g} rad from vertical (roll phi = {phi:.4g}, "
                    f"pitch theta = {theta:.4g} rad; limit pi/2 - {margin:g} = {limit:.4g})"
                )
            raise SingularAttitudeError(
                f"reference {self.name!r} requires {what} at t = {times[i]:.4g} s; "
                "slow it down or reduce its accelerations"
            )


def _vec3(name: str, value: Sequence[float]) -> tuple[float, float, float]:
    a = v.vector(name, value, 3)
    return (float(a[0]), float(a[1]), float(a[2]))


def hover(position: Sequence[float] = (0.0, 0.0, -10.0), heading: float = 0.0) -> Reference:
    """Hover at a fixed NED ``position`` [m] with fixed ``heading`` [rad]."""
    p = _vec3("position", position)
    h = v.finite("heading", heading)
    return Reference(
        "hover",
        lambda t: ca.DM(p) + 0 * t,
        lambda t: h + 0 * t,
        {"kind": "hover", "position": list(p), "heading": h},
    )


def circle(
    radius: float = 5.0,
    period: float = 20.0,
    center: Sequence[float] = (0.0, 0.0, -10.0),
    heading: str = "tangent",
) -> Reference:
    """Level circle of ``radius`` [m] flown in ``period`` [s] around ``center``.

    ``heading="tangent"`` turns the nose along the path; ``"fixed"`` keeps ψ_d = 0.
    """
    return helix(radius=radius, period=period, climb_rate=0.0, center=center, heading=heading, _kind="circle")


def helix(
    radius: float = 5.0,
    period: float = 20.0,
    climb_rate: float = 0.5,
    center: Sequence[float] = (0.0, 0.0, -10.0),
    heading: str = "tangent",
    _kind: str = "helix",
) -> Reference:
    """Climbing helix: circle of ``radius`` [m], ``period`` [s], climb ``climb_rate`` [m/s].

    Starts at ``center + (radius, 0, 0)``; the altitude increases (z decreases,
    NED) at ``climb_rate``.
    """
    r = v.positive("radius", radius)
    T = v.positive("period", period)
    c = v.finite("climb_rate", climb_rate)
    ctr = _vec3("center", center)
    if heading not in ("tangent", "fixed"):
        raise ParameterError(f"heading must be 'tangent' or 'fixed'; got {heading!r}")
    w = 2 * math.pi / T

    def rho(t: ca.SX) -> ca.SX:
        return ca.vertcat(ctr[0] + r * ca.cos(w * t), ctr[1] + r * ca.sin(w * t), ctr[2] - c * t)

    def psi(t: ca.SX) -> ca.SX:
        return (w * t + math.pi / 2) if heading == "tangent" else 0 * t

    spec = {"kind": _kind, "radius": r, "period": T, "center": list(ctr), "heading": heading}
    if _kind == "helix":
        spec["climb_rate"] = c
    return Reference(_kind, rho, psi, spec)


def figure_eight(
    size: float = 6.0,
    period: float = 30.0,
    center: Sequence[float] = (0.0, 0.0, -10.0),
    vertical: float = 0.5,
    heading: float = 0.0,
) -> Reference:
    """Lemniscate-like figure eight: x = a sin(ωt), y = (a/2) sin(2ωt), z with a small bob.

    ``size`` a [m], ``period`` [s] for one full eight, ``vertical`` the
    amplitude [m] of a z oscillation at 2ω, fixed ``heading`` [rad].
    """
    a = v.positive("size", size)
    T = v.positive("period", period)
    ctr = _vec3("center", center)
    vz = v.finite("vertical", vertical)
    h = v.finite("heading", heading)
    w = 2 * math.pi / T

    def rho(t: ca.SX) -> ca.SX:
        return ca.vertcat(
            ctr[0] + a * ca.sin(w * t),
            ctr[1] + 0.5 * a * ca.sin(2 * w * t),
            ctr[2] + vz * ca.sin(2 * w * t),
        )

    spec = {"kind": "figure_eight", "size": a, "period": T, "center": list(ctr), "vertical": vz, "heading": h}
    return Reference("figure_eight", rho, lambda t: h + 0 * t, spec)


def custom(
    rho: Sequence[str] | Callable[[ca.SX], ca.SX],
    psi: str | Callable[[ca.SX], ca.SX] = "0",
    name: str = "custom",
) -> Reference:
    """User reference from three expressions of t (strings or callables) and a heading.

    Examples
    --------
    >>> ref = custom(["3*cos(0.2*t)", "3*sin(0.2*t)", "-10 - 0.1*t"], "0.2*t")
    """
    if callable(rho):
        rho_fn = rho
        spec_rho: object = getattr(rho, "__name__", "callable")
    else:
        if isinstance(rho, str) or len(rho) != 3:
            raise ParameterError(f"rho must be three expressions of t; got {rho!r}")
        texts = [str(s) for s in rho]
        for i, s in enumerate(texts):
            parse_expression(s, ca.SX.sym("t"), name=f"rho[{i}]")

        def rho_fn(t: ca.SX) -> ca.SX:
            return ca.vertcat(*[parse_expression(s, t, name=f"rho[{i}]") for i, s in enumerate(texts)])

        spec_rho = texts
    if callable(psi):
        psi_fn = psi
        spec_psi: object = getattr(psi, "__name__", "callable")
    else:
        text = str(psi)
        parse_expression(text, ca.SX.sym("t"), name="psi")

        def psi_fn(t: ca.SX) -> ca.SX:
            return parse_expression(text, t, name="psi")

        spec_psi = text
    return Reference(name, rho_fn, psi_fn, {"kind": "custom", "rho": spec_rho, "psi": spec_psi})


# ------------------------------------------------------------- runtime parameters
@dataclass(frozen=True)
class ParametricReference:
    """A reference whose numeric parameters are symbolic inputs (for generated code).

    Attributes
    ----------
    kind : str
        The scenario's reference kind.
    names, units : tuple of str
        Parameter names (``center`` split into ``center_x/y/z``) and units.
    defaults : ndarray
        The values of the reference it was built from.
    function : casadi.Function
        ``reference_p(t, q) -> REFERENCE_OUTPUTS``, equal to
        :attr:`Reference.function` at ``q = defaults`` (same expressions, the
        numbers replaced by symbols; derivatives by CasADi).
    period : str or None
        Name of the parameter that is the reference's period (ρ_d, ψ_d mod 2π
        repeat after it), None if the reference is not periodic.
    climb : str or None
        Name of the climb rate c of a helix: ρ_d(t + P) = ρ_d(t) − c·P·e3.
    """

    kind: str
    names: tuple[str, ...]
    units: tuple[str, ...]
    defaults: np.ndarray
    function: ca.Function = field(repr=False, compare=False)
    period: str | None = None
    climb: str | None = None

    def __call__(self, t: ca.SX, q: ca.SX) -> list[ca.SX]:
        """The outputs at time ``t`` for parameters ``q`` (expressions)."""
        return self.function(t, q)


def parametric_reference(reference: Reference) -> ParametricReference:
    """The built-in ``reference`` with its numeric parameters as symbolic inputs.

    Hover: position (3), heading; circle: radius, period, center (3); helix:
    radius, period, climb_rate, center (3); figure_eight: size, period, center
    (3), vertical, heading. ``custom`` references have no parameters (their
    expressions stay literal). The expressions are those of :func:`hover`,
    :func:`helix` and :func:`figure_eight`.
    """
    spec = reference.spec
    kind = spec.get("kind", "custom")
    center = ("center_x", "center_y", "center_z")
    if kind == "hover":
        names, units = ("position_x", "position_y", "position_z", "heading"), ("m", "m", "m", "rad")
        defaults = [*spec["position"], spec["heading"]]
    elif kind in ("circle", "helix"):
        names = ("radius", "period", *(("climb_rate",) if kind == "helix" else ()), *center)
        units = ("m", "s", *(("m/s",) if kind == "helix" else ()), "m", "m", "m")
        defaults = [spec["radius"], spec["period"], *([spec["climb_rate"]] if kind == "helix" else []), *spec["center"]]
    elif kind == "figure_eight":
        names = ("size", "period", *center, "vertical", "heading")
        units = ("m", "s", "m", "m", "m", "m", "rad")
        defaults = [spec["size"], spec["period"], *spec["center"], spec["vertical"], spec["heading"]]
    else:
        names, units, defaults = (), (), []
    q = ca.SX.sym("q", len(names))
    par = dict(zip(names, ca.vertsplit(q), strict=True)) if names else {}
    if kind == "hover":

        def rho(t: ca.SX) -> ca.SX:
            return ca.vertcat(par["position_x"], par["position_y"], par["position_z"]) + 0 * t

        def psi(t: ca.SX) -> ca.SX:
            return par["heading"] + 0 * t

    elif kind in ("circle", "helix"):
        c = par["climb_rate"] if kind == "helix" else 0.0
        tangent = spec["heading"] == "tangent"

        def rho(t: ca.SX) -> ca.SX:
            w = 2 * math.pi / par["period"]
            r = par["radius"]
            return ca.vertcat(
                par["center_x"] + r * ca.cos(w * t), par["center_y"] + r * ca.sin(w * t), par["center_z"] - c * t
            )

        def psi(t: ca.SX) -> ca.SX:
            return (2 * math.pi / par["period"] * t + math.pi / 2) if tangent else 0 * t

    elif kind == "figure_eight":

        def rho(t: ca.SX) -> ca.SX:
            w = 2 * math.pi / par["period"]
            a = par["size"]
            return ca.vertcat(
                par["center_x"] + a * ca.sin(w * t),
                par["center_y"] + 0.5 * a * ca.sin(2 * w * t),
                par["center_z"] + par["vertical"] * ca.sin(2 * w * t),
            )

        def psi(t: ca.SX) -> ca.SX:
            return par["heading"] + 0 * t

    else:
        rho, psi = reference.rho, reference.psi
    t = ca.SX.sym("t")
    derivs = [ca.reshape(ca.SX(rho(t)), 3, 1)]
    for _ in range(4):
        derivs.append(ca.jacobian(derivs[-1], t))
    s = ca.SX(psi(t))
    s1 = ca.jacobian(s, t)
    s2 = ca.jacobian(s1, t)
    fun = ca.Function("reference_p", [t, q], [*derivs, s, s1, s2], ["t", "q"], list(REFERENCE_OUTPUTS))
    return ParametricReference(
        kind=kind,
        names=tuple(names),
        units=tuple(units),
        defaults=np.asarray(defaults, dtype=float),
        function=fun,
        period="period" if "period" in names else None,
        climb="climb_rate" if kind == "helix" else None,
    )
