"""The fluid-grain exchange of a coupled step: projections of the grains on the mesh, the
drag law, the semi-implicit linearised force and Newton's third law between the phases.

Leysens et al. (2025), sections 3.3, 4.5 and 4.6 (eqs 14-18 and 20-21). The geometry (exact
disc-triangle pieces and the projection matrix) is in ``overlaps``; this module composes it
with the fluid's nodes and the grains' state; the run's grain phase calls it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pfemdem_fenicsx.coupling.closure import BUMP_SUPPORT, PAPER, Closure
from pfemdem_fenicsx.coupling.laws import (
    drag_factor,
    drag_gamma,
    grain_void_fraction,
    self_mobility,
    voidage_disc_overlaps,
)
from pfemdem_fenicsx.coupling.overlaps import (
    Overlaps,
    Projection,
    bump_projection,
    grain_averages,
    lumped_mass,
    mesh_overlaps,
    mesh_overlaps_of,
    nodal_gradient,
    per_area,
)
from pfemdem_fenicsx.coupling.part_sums import PartSums, SummedOverlaps
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.dem.step import ContactLaw, advance
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.pfem.walls import WallSet
from pfemdem_fenicsx.timing import StageTimer


@dataclass
class Exchange:
    """The fluid-grain exchange of one step: the grains' pieces on the mesh, the per-grain
    coefficients of ``F_p = K_p (u_p - v_hat_p) - c_p V_p grad p_p`` and the nodal fields the
    fluid solver receives (``eps``, ``K``, ``v_hat``, ``phi``, and ``v`` for the grain flux
    of the continuity equation). Nodes without cells (particles outside the mesh) carry
    eps = 1 and no exchange."""

    ov: Overlaps | Projection  # the momentum's projection (the kernel's, or the own pieces)
    mass: np.ndarray  # lumped nodal mass
    volume: np.ndarray  # immersed area of each grain (its pieces)
    beta: np.ndarray  # drag factor of eq (15), kg/s per unit depth
    K_p: np.ndarray
    c_p: np.ndarray
    v_hat: np.ndarray  # (n, 2) grain velocity without fluid forces
    fields: dict[str, np.ndarray]
    overshoot: int  # nodes where overlapping grains pushed the solid fraction past 1
    scheme: str
    beta_m: np.ndarray  # beta M of the self-induced correction (0 without it)
    own: Overlaps | None = None  # the grains' own pieces (the continuity's flux); ov: the rest
    sums: PartSums | None = None  # the mesh spread over the ranks: their sums (part_sums)

    def __post_init__(self):
        if self.own is None:
            self.own = self.ov


def grain_exchange(
    y: np.ndarray,
    r: np.ndarray,
    m: np.ndarray,
    v: np.ndarray,
    f_contact: np.ndarray,
    x: np.ndarray,
    cells: np.ndarray,
    u_n: np.ndarray,
    rho: float,
    eta: float,
    dt: float,
    gravity,
    *,
    drag_eps: np.ndarray | None = None,
    closure: Closure = PAPER,
    age: np.ndarray | None = None,
    pieces: Overlaps | None = None,
    sums: PartSums | None = None,
) -> Exchange:
    """Project grains (y, r, m, v) onto the mesh (x, cells) and linearise their fluid force
    for the coming fluid solve (eqs 14-18 and 20-21).

    ``closure`` (``Closure``; default the paper's, ``PAPER``) says how: over which kernel
    the grain is spread and samples the fluid, which void fraction its drag sees (unless
    ``drag_eps`` gives it) and whether its own disturbance is taken out of the velocity the
    drag sees. ``age``: how long each grain has been in the fluid (s), for the self-induced
    correction (None: 0, no correction). ``pieces``: the grains' own pieces in this mesh
    (``mesh_overlaps``), if already computed (they are not changed). ``sums``: the mesh
    (x, cells) is this rank's part of a mesh spread over the ranks, and every rank passes
    all the grains (``part_sums``).

    The drag factor beta_p uses gamma of eq (15) at the slip velocity of the start of the step
    (gamma^n), times the grain's immersed area. ``closure.scheme = "semi-implicit"`` folds the
    prediction v* of eq (21) into the force: with a = m/dt, K_p = a beta / (a + beta),
    c_p = a / (a + beta) and v_hat = v^n + dt (g + F_c^n / m), so that the fluid sees the
    drag implicitly and K_p never exceeds a. ``"explicit"`` is the classic lagged
    force K_p = beta, c_p = 1, v_hat = v^n, applied to the fluid at u^n (kept to show where
    it fails, section 4.6). The grains' flux in the continuity equation is implicit too
    (``forms.continuity_form``, ``grain_flux``): ``phi``, ``q`` and ``kappa`` are the nodal
    projections of c_p, c_p v_hat and c_p dt V / m, and ``v`` is the projected v^n of
    eq (17) (kept for output; the explicit scheme's flux is (1 - eps) v^n, which is what
    phi = 1 - eps, q = (1 - eps) v^n, kappa = 0 give).
    """
    scheme, eps_min = closure.scheme, closure.eps_min
    n = len(y)
    wide = closure.kernel_radius > 1.0
    if wide and closure.kernel == "top-hat":
        own, ov = mesh_overlaps_of(y, [r, closure.kernel_radius * np.asarray(r)], x, cells)
    else:
        own = ov = pieces if pieces is not None else mesh_overlaps(y, r, x, cells)
    if closure.volume_factor != 1.0:  # the grains' volume in the coupling (2D-3D)
        scaled = replace(own, area=own.area * closure.volume_factor, _P=None, _csr=None)
        ov = scaled if ov is own else ov
        own = scaled
    pieces_here = own  # this rank's own pieces (with sums; else all of them)
    if sums is not None:
        own = SummedOverlaps(own, sums)
        ov = own if ov is pieces_here else ov
    volume = own.grain_area(n)  # the grain's immersed area (times the volume factor)
    mass = lumped_mass(x, cells) if sums is None else sums.nodes(lumped_mass(x, cells))
    if wide and closure.kernel == "top-hat":
        wide_area = ov.grain_area(n) if sums is None else sums.grains(ov.grain_area(n))
        scale = np.divide(volume, wide_area, out=np.zeros(n), where=wide_area > 0)
        ov.area = ov.area * scale[ov.grain]  # each grain projects its immersed area
        keep = ov.area > 0
        lam = ov.weights(x, cells)[keep]
        ov = Overlaps(ov.grain[keep], ov.cell[keep], ov.area[keep], ov.centroid[keep], n)
        ov._lam = lam
        ov = ov if sums is None else SummedOverlaps(ov, sums)
    elif wide:
        H = BUMP_SUPPORT * closure.kernel_radius * np.asarray(r)
        ov = bump_projection(y, H, volume, x, cells, fallback=pieces_here,
                             grain_sum=sums.grains if sums is not None else None)  # fmt: skip
        # its grain areas are the grains' immersed areas already
        ov = ov if sums is None else SummedOverlaps(ov, sums, areas_summed=True)
    has = mass > 0
    ub = grain_averages(ov, x, cells, u_n, n)
    screened = closure.self_induced and age is not None and n
    disc = None  # once: voidage and screening
    if drag_eps is None or screened:
        disc = voidage_disc_overlaps(y, r, closure.eps_scale)
    if drag_eps is None:
        drag_eps = drag_void_fraction(y, r, closure, disc)
    d = 2.0 * r
    slip = np.linalg.norm(ub - v, axis=1)
    beta = drag_factor(drag_gamma(drag_eps, slip, d, rho, eta, closure.drag_law), volume, d, eta)
    beta_m = np.zeros(n)
    if screened:
        beta, beta_m = _undisturbed_drag(
            closure, y, r, d, volume, drag_eps, slip, rho, eta, np.asarray(age, dtype=float), disc
        )
    if scheme == "semi-implicit":
        a = m / dt
        K_p, c_p = a * beta / (a + beta), a / (a + beta)
        v_hat = v + dt * (np.asarray(gravity, dtype=float) + f_contact / m[:, None])
    else:
        K_p, c_p, v_hat = beta.copy(), np.ones(n), v.copy()
    safe_mass = np.where(has, mass, 1.0)  # nodes without cells receive nothing anyway
    kappa_p = c_p * dt * volume / m if scheme == "semi-implicit" else np.zeros(n)
    # the projections: P times the per-grain columns [beta s, beta s v_hat, c_p, 1] for the
    # momentum (drag, pressure share and the solid of eq 16, on the kernel's pieces) and
    # [c_p, c_p v_hat, kappa_p, v, 1] for the grains' flux in the continuity equation (on
    # the grain's own pieces)
    b = per_area(ov, np.asarray(K_p, dtype=float))
    gd = v.shape[1]
    ones = np.ones(n)
    momentum = ov.project(x, cells, np.column_stack([b, b[:, None] * v_hat, c_p, ones]))
    flux_out = own.project(x, cells, np.column_stack([c_p, c_p[:, None] * v_hat, kappa_p, v, ones]))
    solid, solid_own = momentum[:, -1], flux_out[:, -1]
    eps = np.ones(len(x))
    eps[has] = 1.0 - solid[has] / mass[has]
    overshoot = (int(np.count_nonzero(eps < -1e-12)) if sums is None
                 else sums.count(eps < -1e-12))  # fmt: skip
    eps = np.clip(eps, eps_min, 1.0)
    out = np.column_stack([momentum[:, : 1 + gd], flux_out[:, :-1]])
    phi_momentum = momentum[:, 1 + gd] / np.where(has, mass, 1.0)
    bw, bv = out[:, 0], out[:, 1 : 1 + gd]
    with np.errstate(invalid="ignore", divide="ignore"):
        vh = np.where(bw[:, None] > 0, bv / bw[:, None], 0.0)
    K = bw / safe_mass
    phi = out[:, 1 + gd] / safe_mass
    q = out[:, 2 + gd : 2 + 2 * gd] / safe_mass[:, None]
    kappa = out[:, 2 + 2 * gd] / safe_mass
    flux = out[:, 3 + 2 * gd :]
    v_nodal = np.zeros_like(flux)
    on = solid_own > 0
    v_nodal[on] = flux[on] / solid_own[on, None]
    fields = {"eps": eps, "K": K, "v_hat": vh, "phi": phi_momentum, "q": q, "kappa": kappa,
              "v": v_nodal, "phi_c": phi}  # fmt: skip
    return Exchange(ov, mass, volume, beta, K_p, c_p, v_hat, fields, overshoot, scheme, beta_m, own,
                    sums)  # fmt: skip


def pressure_gradient(ex: Exchange, x: np.ndarray, cells: np.ndarray, p: np.ndarray):
    """``nodal_gradient`` of p on the exchange's mesh (over the ranks with ``ex.sums``)."""
    if ex.sums is None:
        return nodal_gradient(x, cells, p, ex.mass)
    G = ex.sums.nodes(nodal_gradient(x, cells, p, np.ones(len(x))))
    return np.divide(G, ex.mass[:, None], out=np.zeros_like(G), where=ex.mass[:, None] > 0)


def _surface_loads(ex: Exchange, x: np.ndarray, surface, p: np.ndarray):
    """``surface_loads`` on the exchange's mesh, or None without a free surface (every rank
    computes them with ``ex.sums``: a rank's part may hold none of it)."""
    if surface is None or (len(surface) == 0 and ex.sums is None):
        return None
    S = surface_loads(x, surface, p)
    return S if ex.sums is None else ex.sums.nodes(S)


def drag_void_fraction(y: np.ndarray, r: np.ndarray, closure: Closure = PAPER,
                       disc=None) -> np.ndarray:  # fmt: skip
    """The void fraction each grain's drag sees under ``closure`` (``grain_void_fraction``
    over discs of ``closure.eps_scale`` radii, the grain's own area in or out as
    ``closure.drag_eps`` says, the solid scaled by ``closure.volume_factor``). It needs only
    the grains within (eps_scale + 1) r_max of each (``disc``: their
    ``voidage_disc_overlaps``, if already computed)."""
    eps = grain_void_fraction(y, r, closure.eps_scale, closure.drag_eps == "disc", disc)
    if closure.volume_factor != 1.0:
        eps = 1.0 - closure.volume_factor * (1.0 - eps)
    return eps


def _undisturbed_drag(closure, y, r, d, volume, drag_eps, slip, rho, eta, age, disc):
    """beta / (1 - beta M) and beta M (``Closure.self_induced``): the drag on the sampled
    velocity that gives the law's beta times the slip on the undisturbed one. The grain's
    own force F moves the fluid it samples by -M F, so u_sampled = u_undisturbed - M F and
    F = beta (u_undisturbed - v) = beta (u_sampled - v) / (1 - beta M).

    M = ``self_mobility`` of a Gaussian with the kernel's second moment, sigma^2 =
    (k r)^2 / 4 (the top-hat's, and the bump's by its support sqrt 2 k r); the slip is
    the undisturbed one (fixed-point passes: gamma depends on it); the screening is the
    other grains' drag per unit fluid mass in the voidage disc, each counted whole, wet or
    not (a packing screens the disturbance within a few grains)."""
    n = len(y)
    sigma2 = (closure.kernel_radius * r) ** 2 / 4.0
    R = closure.eps_scale * r
    p, q, lens = disc  # voidage_disc_overlaps, shared with the voidage
    frac = lens / (np.pi * r[q] ** 2)
    full = np.pi * r**2  # the neighbours screen as a porous medium, wet or not
    und = slip
    for _ in range(2):
        gamma = drag_gamma(drag_eps, und, d, rho, eta, closure.drag_law)
        beta = drag_factor(gamma, volume, d, eta)
        screen = drag_factor(gamma, full, d, eta)[q] * frac
        drag_density = np.bincount(p, screen, minlength=n) / (np.pi * (R**2 - r**2))
        M = self_mobility(sigma2, eta / rho, rho, und, age, drag_density / rho)
        beta_m = beta * M
        if (beta_m >= closure.max_beta_m).any():
            k = int(np.argmax(beta_m))
            raise SimulationError(
                f"self-induced correction: grain {k} has beta M = {beta_m[k]:.3g} >= "
                f"{closure.max_beta_m} (its own disturbance would be most of the velocity it "
                f"samples; {int((beta_m >= closure.max_beta_m).sum())} grains): widen the "
                f"kernel (coupling.kernel_radius = {closure.kernel_radius:g}) or turn "
                f"coupling.self_induced off"
            )
        und = slip / (1.0 - beta_m)
    return beta / (1.0 - beta_m), beta_m


def surface_loads(x: np.ndarray, edges: np.ndarray, p: np.ndarray) -> np.ndarray:
    """S_i = int_Gamma phi_i p n over the boundary ``edges`` (node pairs, fluid on their
    left, n the outward normal) for a P1 pressure p: the nodal loads of the traction p n,
    exact (on an edge of length L, (2 p_i + p_j) L n / 6 at node i)."""
    S = np.zeros((len(x), 2))
    if edges is None or len(edges) == 0:
        return S
    a, b = edges[:, 0], edges[:, 1]
    d = x[b, :2] - x[a, :2]
    N = np.column_stack([d[:, 1], -d[:, 0]])  # outward normal times length
    wa, wb = (2.0 * p[a] + p[b]) / 6.0, (p[a] + 2.0 * p[b]) / 6.0
    for k in (0, 1):
        S[:, k] = np.bincount(a, wa * N[:, k], minlength=len(x)) + np.bincount(
            b, wb * N[:, k], minlength=len(x)
        )
    return S


def fluid_force_on_grains(
    ex: Exchange,
    x: np.ndarray,
    cells: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    grad_p: np.ndarray | None = None,
    surface: np.ndarray | None = None,
    loads: np.ndarray | None = None,
) -> np.ndarray:
    """F_p = K_p (u_p - v_hat_p) - c_p [V_p (grad p)_p - (P^T M^-1 S)_p] per grain (N per
    unit depth), with u the velocity the fluid solve used in the drag (u^{n+1} for the
    semi-implicit scheme, u^n for the explicit one) and p = p^{n+1}.

    The last term is the grain's share of the free-surface traction on the cut through it
    (``surface``: the free-surface edges, fluid on their left; S = ``surface_loads``): the
    pressure force on a grain the free surface cuts is -int over its wetted boundary of p n,
    which is -int (grad p) over its immersed part plus int p n over the cut. The fluid's
    form moves the same share, phi p n, off the fluid (``forms.vans_form``, ``ds_outflow``).
    The grain averages use the same pieces and weights as the fluid's exchange terms, so
    the fluid receives exactly -sum_p F_p. ``grad_p``: the ``nodal_gradient`` of p, and
    ``loads``: the ``surface_loads`` of p on ``surface``, if already computed."""
    n = len(ex.K_p)
    if grad_p is None:
        grad_p = pressure_gradient(ex, x, cells, p)
    gd = u.shape[1]
    cols = [u, grad_p]
    if loads is None:
        loads = _surface_loads(ex, x, surface, p)
    if loads is not None:
        cols.append(loads / np.where(ex.mass > 0, ex.mass, 1.0)[:, None])
    # the grain averages of u and grad p and the grains' share of M^-1 S: one product
    PT_f = ex.ov.restrict(x, cells, np.column_stack(cols), n)
    area = ex.ov.grain_area(n)
    inv = np.divide(1.0, area, out=np.zeros(n), where=area > 0)[:, None]
    ub, gp = PT_f[:, :gd] * inv, PT_f[:, gd : 2 * gd] * inv
    F = ex.K_p[:, None] * (ub - ex.v_hat) - (ex.c_p * ex.volume)[:, None] * gp
    if loads is not None:
        F += ex.c_p[:, None] * PT_f[:, 2 * gd :]
    return F


def force_on_fluid(
    ex: Exchange,
    x: np.ndarray,
    cells: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    grad_p: np.ndarray | None = None,
    surface: np.ndarray | None = None,
    loads: np.ndarray | None = None,
) -> np.ndarray:
    """The total force (per unit depth) the grains' exchange terms put on the fluid in its
    momentum equation, evaluated as the forms integrate them: -sum_i M_ii K_i (u_i - v_hat_i)
    (vertex quadrature) + sum_i phi_i int phi_i grad p - sum_i phi_i S_i on the free
    surface. Newton's third law: it equals minus the sum of ``fluid_force_on_grains`` (a
    run's diagnostic; the tests check it against the vector dolfinx assembles). ``grad_p``,
    ``loads``: as ``fluid_force_on_grains``."""
    f = ex.fields
    if grad_p is None:
        grad_p = pressure_gradient(ex, x, cells, p)
    drag = -(ex.mass * f["K"])[:, None] * (u - f["v_hat"])
    press = f["phi"][:, None] * ex.mass[:, None] * grad_p
    total = lambda a: a.sum(axis=0) if ex.sums is None else ex.sums.total(a)  # noqa: E731
    out = total(drag + press)
    if loads is None:
        loads = _surface_loads(ex, x, surface, p)
    if loads is not None:
        out -= total(f["phi"][:, None] * loads)
    return out


def fluid_force_and_balance(
    ex: Exchange,
    x: np.ndarray,
    cells: np.ndarray,
    u_n: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    timer: StageTimer,
    force_scale: float = 0.0,
    surface: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """The first half of ``step_grains_in_fluid``: the fluid force on each grain and the
    relative mismatch of Newton's third law against what the fluid received ("coupling")."""
    with timer("coupling"):
        u_drag = u_n if ex.scheme == "explicit" else u
        gp = pressure_gradient(ex, x, cells, p)
        S = _surface_loads(ex, x, surface, p)
        F = fluid_force_on_grains(ex, x, cells, u_drag, p, gp, loads=S)
        back = force_on_fluid(ex, x, cells, u_drag, p, gp, loads=S)
        scale = max(float(np.abs(F).sum()), force_scale)
        mismatch = float(np.abs(back + F.sum(axis=0)).max()) / scale if scale > 0 else 0.0
    return F, mismatch


def step_grains_in_fluid(
    g: Grains,
    ex: Exchange,
    x: np.ndarray,
    cells: np.ndarray,
    u_n: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    t: float,
    dt: float,
    gravity: np.ndarray,
    walls: WallSet | None,
    law: ContactLaw,
    fraction: float = 0.1,
    timer: StageTimer | None = None,
    force_scale: float = 0.0,
    surface: np.ndarray | None = None,
):
    """After the fluid solve (u, p on the nodes x, cells of the exchange ``ex``; u_n the
    velocity the explicit scheme's drag used): the fluid force on each grain, the relative
    mismatch of Newton's third law against what the fluid received, then the sub-stepped NSCD
    step from t to t + dt with that force. Returns (F, mismatch, contact force of the step,
    advance info); the contact force is m dv/dt - m g - F, the F_c^n of eq (20) for the next
    step. ``surface``: the free-surface edges (``fluid_force_on_grains``).

    The mismatch is relative to the larger of sum |F| and ``force_scale`` (the run passes the
    buoyancy of all its grains immersed): while the grains only graze the water (a landslide
    before it enters) the forces are 1e-16 N and their round-off, 1e-17 N, is not a
    relative error of 50%."""
    timer = timer or StageTimer()
    F, mismatch = fluid_force_and_balance(ex, x, cells, u_n, u, p, timer, force_scale, surface)
    with timer("dem"):
        v0 = g.v.copy()
        info = advance(g, t, dt, gravity, walls, law, force=F, fraction=fraction,
                                  timer=timer)  # fmt: skip
    m = g.m[:, None]
    return F, mismatch, m * (g.v - v0) / dt - m * np.asarray(gravity) - F, info
