"""Diesel engine torque: full-load curve, drag-torque map, governor, torque build-up lag.

The quantities, all backend-generic (numpy or CasADi, :mod:`dmu_control.model.chain`):

* the full-load curve ``M_fl(n)`` of the data sheet, a *brake* (net) torque at
  the flywheel; below the stall speed it falls to zero over
  ``engine.stall_band`` (a diesel engine cannot sustain combustion there);
* the drag torque ``M_drag(n)`` (friction and pumping) of ``engine.drag_speed``
  / ``engine.drag_torque``, which replaces the linear ``b1 n`` where given;
* the governor (droop, PI or none) asks for a combustion torque in
  ``[0, M_fl + M_drag]``, so that the net torque at full load is the data
  sheet's;
* optionally a first-order lag ``engine.torque_lag`` between the governor's
  demand and the torque delivered (turbocharger boost build-up).

The drives that start the engine from rest (the paper's eq. 11: ``flexible``,
``lamellar-paper``) use the paper's idealised torque source instead, which
delivers the full-load curve's lowest value down to 0 rpm (``idealised=True``).
"""

from __future__ import annotations

from typing import Any

from dmu_control.config.scenario import Engine
from dmu_control.model.chain import NUMPY, Backend, Env, Table1D

#: Name of the chain input carrying the governor's speed request, rad/s.
SPEED_REQUEST = "w_set"
#: Rounded corners of the full-load and drag curves (a share of the shorter segment beside each
#: breakpoint, :class:`~dmu_control.model.table.Table1D`): a data sheet samples smooth curves at a few
#: speeds, and the kinks of their linear interpolation, inside a collocation interval, stopped IPOPT
#: (measured: a 55 t launch riding the torque reserve across the 700 rpm breakpoint hopped for 300
#: iterations; with the corners rounded it converged in 60).  Outside the blends (+-10 % of a segment)
#: the curves are the data sheet's; at a breakpoint they move by ``3/16 x slope change x corner x
#: segment``: 2.5 N m of 1500 N m at 700 rpm on the shipped railcars.
CURVE_CORNER = 0.1
#: Speed over which the drag torque's direction changes sign through standstill, rad/s (so that a
#: standing engine has no drag and the drag always opposes the motion).
DRAG_SIGN_BAND = 1.0


def full_load_table(e: Engine) -> Table1D:
    """Full-load (brake) torque vs engine speed (rad/s) of the data sheet, held constant outside the table."""
    return Table1D(tuple(e.full_load_speed), tuple(e.full_load_torque), CURVE_CORNER)


def stall_factor(e: Engine, bk: Backend, omega: Any) -> Any:
    """Fraction of the combustion torque available: 1 from the stall speed up, falling linearly to 0 over
    ``stall_band`` below it (1 everywhere for an engine without a stall speed)."""
    if e.stall_speed <= 0.0:
        return 1.0 + 0.0 * omega
    return Table1D((e.stall_speed - e.stall_band, e.stall_speed), (0.0, 1.0))(bk, omega)


def drag_torque(e: Engine, bk: Backend, omega: Any) -> Any:
    """Drag torque of the engine's friction and pumping, N m, positive against positive speed.

    ``M_drag(|n|)`` of the drag map times the direction of motion (a ramp over
    :data:`DRAG_SIGN_BAND` through standstill); 0 without a map (the linear
    ``b1`` is then a damper of the chain).
    """
    if not e.drag_speed:
        return 0.0 * omega
    sign = bk.fmin(bk.fmax(omega / DRAG_SIGN_BAND, -1.0), 1.0)
    return Table1D(tuple(e.drag_speed), tuple(e.drag_torque), CURVE_CORNER)(bk, bk.fabs(omega)) * sign


def combustion_limit(e: Engine, bk: Backend, omega: Any, idealised: bool = False) -> Any:
    """Largest combustion torque, N m: ``(M_fl + M_drag)`` times the stall factor (``idealised``: the
    full-load curve held at its lowest value down to 0 rpm, no stall)."""
    m = full_load_table(e)(bk, omega) + drag_torque(e, bk, bk.fmax(omega, 0.0))
    return m if idealised else m * stall_factor(e, bk, omega)


def governor_demand(e: Engine, omega: Any, integral: Any = 0.0, setpoint: Any = None) -> Any:
    """Torque the governor asks for before any limit, N m.

    ``droop``: ``K_p (omega_set - omega)``; ``pi``: adds ``K_i * integral`` (the
    integrated speed error).  ``setpoint`` is the speed request, rad/s (default
    the scenario's ``speed_setpoint``; the control unit may vary it during a
    launch).
    """
    w_set = e.speed_setpoint if setpoint is None else setpoint
    demand = e.governor_gain * (w_set - omega)
    if e.governor == "pi":
        demand = demand + e.governor_integral_gain * integral
    return demand


def governor_torque(e: Engine, bk: Backend, omega: Any, integral: Any = 0.0, setpoint: Any = None,
                    idealised: bool = False) -> Any:
    """Combustion torque demanded by the governor and limited to ``[0, combustion_limit]``.

    ``none``: full load at every speed; else :func:`governor_demand` clipped.
    """
    mmax = combustion_limit(e, bk, omega, idealised)
    if e.governor == "none":
        return mmax
    return bk.fmin(bk.fmax(governor_demand(e, omega, integral, setpoint), 0.0), mmax)


def pi_integrator_rate(e: Engine, bk: Backend, omega: Any, integral: Any, setpoint: Any = None,
                       idealised: bool = False) -> Any:
    """d(integral)/dt with back-calculation anti-windup (tracking gain Ki/Kp)."""
    w_set = e.speed_setpoint if setpoint is None else setpoint
    unsat = governor_demand(e, omega, integral, w_set)
    sat = governor_torque(e, bk, omega, integral, w_set, idealised)
    return (w_set - omega) + (sat - unsat) / e.governor_gain


def equilibrium_torque(e: Engine, omega: float, load: float = 0.0) -> float:
    """Combustion torque that holds the engine at ``omega`` against its drag (map or ``b1``) and an
    external ``load`` (the slipping clutch's torque at the start pressure), N m."""
    return float(drag_torque(e, NUMPY, omega)) + e.damping * omega + load


def equilibrium_integral(e: Engine, omega: float, setpoint: float | None = None, load: float = 0.0) -> float:
    """Initial PI-governor integral that makes the governor deliver :func:`equilibrium_torque` at
    ``omega`` with the speed request ``setpoint``: the engine starts in equilibrium at its launch speed
    (0 for a droop governor, which has no integral)."""
    if e.governor != "pi" or e.governor_integral_gain <= 0:
        return 0.0
    w_set = e.speed_setpoint if setpoint is None else setpoint
    return (equilibrium_torque(e, omega, load) - e.governor_gain * (w_set - omega)) / e.governor_integral_gain


def engine_torque_fn(e: Engine, engine_inertia: str, integrator: str | None, *, lag_state: str | None = None,
                     idealised: bool = False):
    """Element function ``(bk, env) -> M_k`` for :meth:`ChainBuilder.torque`.

    With ``lag_state`` the torque delivered is that aux state (see
    :func:`torque_lag_rate`); else the governor's torque.  The speed request is
    the chain input :data:`SPEED_REQUEST` (its nominal value is the scenario's
    ``speed_setpoint``).
    """

    def torque(bk: Backend, env: Env) -> Any:
        if lag_state is not None:
            return env.aux(lag_state)
        z = env.aux(integrator) if integrator else 0.0
        return governor_torque(e, bk, env.omega(engine_inertia), z, env.u(SPEED_REQUEST), idealised)

    return torque


def torque_lag_rate(e: Engine, engine_inertia: str, integrator: str | None, lag_state: str, *,
                    idealised: bool = False):
    """Aux-state derivative ``(bk, env) -> dM/dt``: the delivered torque follows the governor's with the
    time constant ``engine.torque_lag`` (the boost build-up of a turbocharged engine)."""

    def deriv(bk: Backend, env: Env) -> Any:
        z = env.aux(integrator) if integrator else 0.0
        target = governor_torque(e, bk, env.omega(engine_inertia), z, env.u(SPEED_REQUEST), idealised)
        return (target - env.aux(lag_state)) / e.torque_lag

    return deriv


def drag_fn(e: Engine, engine_inertia: str):
    """Element function ``(bk, env) -> -M_drag`` of the drag map (a torque source with the role ``loss``)."""

    def torque(bk: Backend, env: Env) -> Any:
        return -drag_torque(e, bk, env.omega(engine_inertia))

    return torque
