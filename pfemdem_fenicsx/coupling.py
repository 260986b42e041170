"""The fluid-grain exchange of a coupled step: projections of the grains on the mesh, the
drag law, the semi-implicit linearised force and Newton's third law between the phases.

Leysens et al. (2025), sections 3.3, 4.5 and 4.6 (eqs 14-18 and 20-21). The geometry (exact
disc-triangle pieces and the projection matrix) is in ``overlaps``; this module composes it
with the fluid's nodes and the grains' state. Geometry and physics modules (particles,
walls, grains, fluid) do not import it; the stepper does.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

from mpi4py import MPI

import numpy as np
from scipy.spatial import cKDTree

from . import grains as grains_mod
from . import overlap_kernels
from .build import contact_law_for, grains_for, settle_grains
from .case import Case
from .errors import SimulationError
from .io import SeriesWriter, write_disc_frame
from .overlaps import (
    Overlaps,
    Projection,
    bump_projection,
    grain_averages,
    lens_area,
    lumped_mass,
    mesh_overlaps,
    mesh_overlaps_of,
    nodal_gradient,
    per_area,
)
from .tags import Boundary
from .timing import StageTimer
from .walls import WallSet

# -- fluid-grain force (eqs 14-15, 20-21) ---------------------------------------------------------
DRAG_LAWS = ("paper", "sphere")


def drag_gamma(
    eps: np.ndarray,
    rel_speed: np.ndarray,
    d: np.ndarray,
    rho: float,
    eta: float,
    law: str = "paper",
):
    """gamma of eq (15), with Re_p = rho d |u - v| / eta.

    ``law="paper"``: Dallavalle's drag with Di Felice's voidage function as the paper writes
    it, eps^-2.8 (0.77 sqrt(eps Re_p) + 5.88)^2. ``law="sphere"``: the sphere's
    (3/4) Cd Re with Cd = (0.63 + 4.8 / sqrt(eps Re_p))^2 (Dallavalle's), times the same
    eps^-2.8: the drag of the paper group's own code (its falling-disc case), half the
    paper's at every Re (docs/coupling.md)."""
    if law not in DRAG_LAWS:
        raise ValueError(f"drag law must be one of {DRAG_LAWS}, not {law!r}")
    re = rho * np.asarray(d) * np.asarray(rel_speed) / eta
    eps = np.asarray(eps)
    if law == "sphere":
        return 0.75 * eps**-2.8 * (0.63 * np.sqrt(eps * re) + 4.8) ** 2
    return eps**-2.8 * (0.77 * np.sqrt(eps * re) + 5.88) ** 2


def drag_factor(gamma: np.ndarray, volume: np.ndarray, d: np.ndarray, eta: float):
    """beta = V gamma eta / d^2 (kg/s per unit depth in 2D): the drag force on a grain is
    beta (u - v) (eq 15 integrated over the grain)."""
    return np.asarray(volume) * np.asarray(gamma) * eta / np.asarray(d) ** 2


def voidage_disc_overlaps(y: np.ndarray, r: np.ndarray, scale: float):
    """Ordered pairs (p, q), p != q, of grains whose centres are closer than the voidage
    disc's reach, and the area of grain q inside grain p's disc of ``scale * r_p``: what
    the drag's voidage and the self-induced correction's screening both sum."""
    R = scale * r
    if len(y) < 2:
        e = np.empty(0, dtype=np.int64)
        return e, e, np.empty(0)
    if overlap_kernels.HAVE_NUMBA:  # the pairs whose lens is not empty, in compiled loops
        return overlap_kernels.lens_pairs(y, R, r)
    ij = cKDTree(y).query_pairs(float(R.max() + r.max()), output_type="ndarray")
    p = np.concatenate([ij[:, 0], ij[:, 1]])
    q = np.concatenate([ij[:, 1], ij[:, 0]])
    return p, q, lens_area(np.linalg.norm(y[q] - y[p], axis=1), R[p], r[q])


def grain_void_fraction(
    y: np.ndarray, r: np.ndarray, scale: float = 4.0, own: bool = True, overlaps=None
) -> np.ndarray:
    """The void fraction each grain's drag law sees (eq 15), measured on the grains, not on
    the mesh. ``own=True`` (the paper's closure): 1 - (grain area inside the disc of radius
    scale * r_p around grain p) / (that disc's area); a lone grain sees 1 - 1/scale^2.
    ``own=False`` (the surroundings): the grain itself left out, 1 - (the other grains' area
    in that disc) / (the disc's area less the grain's); a lone grain sees 1, a grain inside
    a packing about the packing's void fraction. The paper does not say which eps enters
    eq (15); the mesh's projected eps falls to eps_min inside a grain once h < d, which would
    make the drag depend on the mesh. These do not. ``overlaps``: the
    ``voidage_disc_overlaps`` of (y, r, scale), if already computed."""
    R = scale * r
    p, _, a = overlaps if overlaps is not None else voidage_disc_overlaps(y, r, scale)
    solid = np.bincount(p, a, minlength=len(y))
    if own:
        return 1.0 - (solid + np.pi * r**2) / (np.pi * R**2)
    return 1.0 - solid / (np.pi * (R**2 - r**2))


@functools.cache
def _gauss_legendre(points: int) -> tuple[np.ndarray, np.ndarray]:
    return np.polynomial.legendre.leggauss(points)


def self_mobility(
    sigma2: np.ndarray,
    nu: np.ndarray | float,
    rho: np.ndarray | float,
    slip: np.ndarray,
    age: np.ndarray,
    screening: np.ndarray | float = 0.0,
    points: int = 8,
) -> np.ndarray:
    """M of each grain (s/kg per unit depth): the velocity that its own force F puts on the
    fluid the grain samples, over F, for a force spread over a Gaussian kernel of variance
    sigma2 (per axis) that pulls on the fluid while moving through it at the speed ``slip``,
    in unsteady Stokes flow of viscosity nu and density rho, in 2D, with a drag
    ``screening`` (1/s, the other grains' drag per unit fluid mass: the Brinkman screening
    of a bed).

    The Fourier transform of the unsteady Stokeslet, averaged over the kernel twice (spread
    and sampled), gives in closed form for the component along the force

        M = 1 / (8 pi rho) int_0^T exp(-screening tau) phi(l^2 / 4a) / a  dtau,

    a = sigma2 + nu tau, l = slip tau, phi(x) = (1 - exp(-x)) / x. The memory T is the
    grain's ``age`` in the fluid, or the time it takes to cross its kernel (2 sigma / slip)
    if that is shorter: the force it applied further back acts on the fluid it has left.
    (Unbounded, the older forcing would still reach it through the far dipole field of the
    momentum it put into the fluid; in a closed tank the walls take that momentum. Measured
    in ``benchmarks/settling_grain.py``, the disturbance of the runs is this near part, to
    a few percent of the grain's speed, at Re 0.2 to 500; docs/coupling.md.) At rest M is
    ln(1 + nu age / sigma2) / (8 pi eta), the slow growth of the Stokes paradox. The
    integral is taken with ``points`` Gauss-Legendre nodes in s = ln(1 + tau / t0), t0 the
    shorter of sigma2 / nu and sigma / slip (8 nodes: 6e-12 of the closed form at rest,
    where 32 trapezoids gave 9e-5)."""
    sigma2, nu, rho, slip, age, screening = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (sigma2, nu, rho, slip, age, screening))
    )
    memory = np.minimum(age, 2.0 * np.sqrt(sigma2) / np.maximum(slip, 1e-300))
    live = memory > 0
    out = np.zeros(sigma2.shape)
    if not live.any():
        return out
    s2, w, T, lam = sigma2[live], slip[live], memory[live], screening[live]
    xg, wg = _gauss_legendre(points)
    nu, rho = nu[live][:, None], rho[live]
    # tau = t0 (e^s - 1), s uniform: t0 the first time scale (diffusion across the kernel or
    # crossing its width), so that the integrand varies smoothly in s (at rest it is constant)
    t0 = np.minimum(s2 / nu[:, 0], np.sqrt(s2) / np.maximum(w, 1e-300))
    top = np.log1p(T / t0)
    sg = 0.5 * (xg[None, :] + 1.0) * top[:, None]
    tau = t0[:, None] * np.expm1(sg)
    a = s2[:, None] + nu * tau
    x = (w[:, None] * tau) ** 2 / (4.0 * a)
    phi = np.ones_like(x)
    big = x > 1e-12
    phi[big] = -np.expm1(-x[big]) / x[big]
    g = np.exp(-lam[:, None] * tau) * phi / a * (t0[:, None] + tau)  # d tau = (t0 + tau) ds
    out[live] = 0.5 * top * (g @ wg) / (8 * np.pi * rho)
    return out


KERNELS = ("bump", "top-hat")
BUMP_SUPPORT = np.sqrt(2.0)  # the bump's support over the top-hat radius of equal moment


@dataclass(frozen=True)
class Closure:
    """How the grains' fluid force is closed on the mesh (issue 16, docs/coupling.md).

    - ``kernel_radius``: each grain's drag is spread over the mesh by a kernel of this many
      radii (the drag force the fluid receives and the fluid velocity the drag sees).
      ``kernel``: ``"bump"`` (the default), the smooth bump (1 - rho^2 / H^2)^2 taken at the
      cell centroids (``overlaps.bump_projection``), with support H = sqrt 2 kernel_radius r
      so that its second moment is the top-hat's; or ``"top-hat"``, the exact pieces of the disc of
      kernel_radius r (issue 16's first kernel: eleven times the grain's own pieces, the
      coupling's largest cost). Either is scaled so that the grain still projects
      exactly its immersed area (near a wall or the free surface the kernel's weight stays
      in the fluid); so are its void fraction and pressure share in the momentum equation
      (at rest the fluid is hydrostatic only where eps and phi come from the same pieces).
      The grains' flux in the continuity equation (phi_c, q, kappa) stays on the grain's own
      pieces: the mesh's area changes by that flux through its boundary, and a kernel
      reaching the free surface made the grains below it carry fluid volume through it
      (the landslide lost 2.7% more area). 1: the grain's own pieces for everything, the
      paper's projection (eqs 16-18).
    - ``drag_eps``: the void fraction of eq (15), ``"surroundings"`` (a lone grain sees 1)
      or ``"disc"`` (the grain counted in, a lone grain sees 1 - 1/eps_scale^2), over discs
      of ``eps_scale`` radii (``grain_void_fraction``).
    - ``self_induced``: the drag sees an estimate of the undisturbed fluid velocity: the
      grain's own disturbance M F (``self_mobility``) is taken out implicitly, so that
      F = beta (u_sampled - v) / (1 - beta M). ``max_beta_m`` bounds beta M: beyond it the
      run stops (a wider kernel is needed), since the correction grows without limit as
      beta M -> 1.
    - ``drag_law``: gamma of eq (15), ``"paper"`` or ``"sphere"`` (``drag_gamma``).
    - ``volume_factor``: the grains' volume in the coupling, relative to their discs' area
      (the peer scales it by 0.8, "to account for 2D-3D discrepancies"): their projected
      solid fraction, immersed volume (buoyancy, drag, flux) and the solid fraction their
      drag's voidage counts. 1: the discs' area.

    ``PAPER`` is the paper's closure; the default is the one docs/coupling.md measures.
    """

    kernel_radius: float = 8.0
    drag_eps: str = "surroundings"
    eps_scale: float = 4.0
    self_induced: bool = True
    max_beta_m: float = 0.5
    drag_law: str = "paper"
    volume_factor: float = 1.0
    kernel: str = "bump"

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, not {self.kernel!r}")
        if not self.kernel_radius >= 1.0:
            raise ValueError(f"kernel_radius must be >= 1, not {self.kernel_radius}")
        if self.drag_eps not in ("surroundings", "disc"):
            raise ValueError(f"drag_eps must be 'surroundings' or 'disc', not {self.drag_eps!r}")
        if not self.eps_scale >= 1.0:
            raise ValueError(f"eps_scale must be >= 1, not {self.eps_scale}")
        if not 0.0 < self.max_beta_m < 1.0:
            raise ValueError(f"max_beta_m must be in (0, 1), not {self.max_beta_m}")
        if self.drag_law not in DRAG_LAWS:
            raise ValueError(f"drag_law must be one of {DRAG_LAWS}, not {self.drag_law!r}")
        if not 0.0 < self.volume_factor <= 1.0:
            raise ValueError(f"volume_factor must be in (0, 1], not {self.volume_factor}")


PAPER = Closure(kernel_radius=1.0, drag_eps="disc", self_induced=False)


def closure_for(case: Case) -> Closure:
    """The exchange's closure a case asks for (``grains.closure`` and its keys)."""
    gs = case.grains
    kw = dict(drag_law=gs.drag_law, volume_factor=gs.volume_factor, kernel=gs.kernel)
    if gs.closure == "paper":
        return Closure(1.0, "disc", gs.drag_eps_scale, False, **kw)
    return Closure(gs.kernel_radius, gs.drag_eps, gs.drag_eps_scale, gs.self_induced, **kw)


DRAG_SCHEMES = ("semi-implicit", "explicit")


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
    eps_min: float = 1e-8,
    scheme: str = "semi-implicit",
    drag_eps: np.ndarray | None = None,
    closure: Closure = PAPER,
    age: np.ndarray | None = None,
) -> Exchange:
    """Project grains (y, r, m, v) onto the mesh (x, cells) and linearise their fluid force
    for the coming fluid solve (eqs 14-18 and 20-21).

    ``closure`` (``Closure``; default the paper's, ``PAPER``) says how: over which kernel
    the grain is spread and samples the fluid, which void fraction its drag sees (unless
    ``drag_eps`` gives it) and whether its own disturbance is taken out of the velocity the
    drag sees. ``age``: how long each grain has been in the fluid (s), for the self-induced
    correction (None: 0, no correction).

    The drag factor beta_p uses gamma of eq (15) at the slip velocity of the start of the step
    (gamma^n), times the grain's immersed area. ``scheme="semi-implicit"`` folds the
    prediction v* of eq (21) into the force: with a = m/dt, K_p = a beta / (a + beta),
    c_p = a / (a + beta) and v_hat = v^n + dt (g + F_c^n / m), so that the fluid sees the
    drag implicitly and K_p never exceeds a. ``scheme="explicit"`` is the classic lagged
    force K_p = beta, c_p = 1, v_hat = v^n, applied to the fluid at u^n (kept to show where
    it fails, section 4.6). The grains' flux in the continuity equation is implicit too
    (``forms.continuity_form``, ``grain_flux``): ``phi``, ``q`` and ``kappa`` are the nodal
    projections of c_p, c_p v_hat and c_p dt V / m, and ``v`` is the projected v^n of
    eq (17) (kept for output; the explicit scheme's flux is (1 - eps) v^n, which is what
    phi = 1 - eps, q = (1 - eps) v^n, kappa = 0 give).
    """
    if scheme not in DRAG_SCHEMES:
        raise ValueError(f"drag scheme must be one of {DRAG_SCHEMES}, not {scheme!r}")
    n = len(y)
    wide = closure.kernel_radius > 1.0
    if wide and closure.kernel == "top-hat":
        own, ov = mesh_overlaps_of(y, [r, closure.kernel_radius * np.asarray(r)], x, cells)
    else:
        own = ov = mesh_overlaps(y, r, x, cells)
    if closure.volume_factor != 1.0:  # the grains' volume in the coupling (2D-3D)
        own.area = own.area * closure.volume_factor
    volume = own.grain_area(n)  # the grain's immersed area (times the volume factor)
    mass = lumped_mass(x, cells)
    if wide and closure.kernel == "top-hat":
        wide_area = ov.grain_area(n)
        scale = np.divide(volume, wide_area, out=np.zeros(n), where=wide_area > 0)
        ov.area = ov.area * scale[ov.grain]  # each grain projects its immersed area
        keep = ov.area > 0
        lam = ov.weights(x, cells)[keep]
        ov = Overlaps(ov.grain[keep], ov.cell[keep], ov.area[keep], ov.centroid[keep], n)
        ov._lam = lam
    elif wide:
        H = BUMP_SUPPORT * closure.kernel_radius * np.asarray(r)
        ov = bump_projection(y, H, volume, x, cells, fallback=own)
    has = mass > 0
    ub = grain_averages(ov, x, cells, u_n, n)
    disc = voidage_disc_overlaps(y, r, closure.eps_scale)  # once: voidage and screening
    if drag_eps is None:
        drag_eps = grain_void_fraction(y, r, closure.eps_scale, closure.drag_eps == "disc", disc)
        if closure.volume_factor != 1.0:
            drag_eps = 1.0 - closure.volume_factor * (1.0 - drag_eps)
    d = 2.0 * r
    slip = np.linalg.norm(ub - v, axis=1)
    beta = drag_factor(drag_gamma(drag_eps, slip, d, rho, eta, closure.drag_law), volume, d, eta)
    beta_m = np.zeros(n)
    if closure.self_induced and age is not None and n:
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
    overshoot = int(np.count_nonzero(eps < -1e-12))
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
    return Exchange(ov, mass, volume, beta, K_p, c_p, v_hat, fields, overshoot, scheme, beta_m, own)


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
                f"kernel (grains.kernel_radius = {closure.kernel_radius:g}) or turn "
                f"grains.self_induced off"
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
        grad_p = nodal_gradient(x, cells, p, ex.mass)
    gd = u.shape[1]
    cols = [u, grad_p]
    if loads is None and surface is not None and len(surface):
        loads = surface_loads(x, surface, p)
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
        grad_p = nodal_gradient(x, cells, p, ex.mass)
    drag = -(ex.mass * f["K"])[:, None] * (u - f["v_hat"])
    press = f["phi"][:, None] * ex.mass[:, None] * grad_p
    total = (drag + press).sum(axis=0)
    if loads is None and surface is not None and len(surface):
        loads = surface_loads(x, surface, p)
    if loads is not None:
        total -= (f["phi"][:, None] * loads).sum(axis=0)
    return total


def step_grains_in_fluid(
    g: grains_mod.Grains,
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
    law: grains_mod.ContactLaw,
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
    with timer("coupling"):
        u_drag = u_n if ex.scheme == "explicit" else u
        gp = nodal_gradient(x, cells, p, ex.mass)
        S = surface_loads(x, surface, p) if surface is not None and len(surface) else None
        F = fluid_force_on_grains(ex, x, cells, u_drag, p, gp, loads=S)
        back = force_on_fluid(ex, x, cells, u_drag, p, gp, loads=S)
        scale = max(float(np.abs(F).sum()), force_scale)
        mismatch = float(np.abs(back + F.sum(axis=0)).max()) / scale if scale > 0 else 0.0
    with timer("dem"):
        v0 = g.v.copy()
        info = grains_mod.advance(g, t, dt, gravity, walls, law, force=F, fraction=fraction,
                                  timer=timer)  # fmt: skip
    m = g.m[:, None]
    return F, mismatch, m * (g.v - v0) / dt - m * np.asarray(gravity) - F, info


class GrainPhase:
    """The grains of a coupled PFEM-DEM run and their exchange with the fluid.

    Rank 0 holds the grains, as it holds the fluid particles; the nodal exchange fields are
    scattered to the fluid solver's ranks through the particle maps. Per step ``project``
    projects the grains on the new mesh and hands eps, K, v_hat, phi and v to the solver
    (Figure 4, "project grains"); after the fluid solve ``advance`` takes the fluid force on
    each grain and runs the sub-stepped NSCD step with it ("solve contacts", "advect"). The
    contact force of that step is kept as F_c^n of eq (20) for the next prediction.

    Collective: the constructor, ``settle``, ``project`` and ``metrics`` (call them on every
    rank). Rank 0 only: ``advance``, ``write`` and ``save``.
    """

    def __init__(
        self, case: Case, comm: MPI.Comm, timer: StageTimer, out: Path, build: bool = True
    ):
        """``build=False``: no grains yet (a restart puts them back, ``checkpoint``)."""
        self.case, self.comm, self.timer, self.out = case, comm, timer, out
        self.root = comm.rank == 0
        self.gs = case.grains
        self.gravity = np.asarray(case.physics.gravity, dtype=float)
        self.law = contact_law_for(case)
        self.closure = closure_for(case)
        # the third law's scale: the buoyancy of every grain immersed (set with the grains)
        self.force_scale = 0.0
        self.g = grains_for(case) if self.root and build else None
        n = self.g.count if self.g is not None else 0
        self.f_contact = np.zeros((n, 2))
        self.f_fluid = np.zeros((n, 2))
        self.age = np.zeros(n)  # time each grain has been in the fluid (self-induced correction)
        self.ex: Exchange | None = None
        self.info: grains_mod.AdvanceInfo | None = None
        self.balance = 0.0  # largest |what the fluid gets + what the grains get| / force scale
        self.volume0: float | None = None  # fluid volume of the first output
        self.series = SeriesWriter(out, "grains", "vtp") if case.output.vtk and self.root else None
        if self.g is not None:
            r = self.g.r
            self.set_force_scale()
            c = self.closure
            how = "the paper's closure" if c == PAPER else (
                f"kernel {c.kernel_radius:g} r, {c.drag_eps} voidage"
                + (", self-induced correction" if c.self_induced else ""))  # fmt: skip
            print(f"  {n} grains, r in [{r.min():.4g}, {r.max():.4g}] m, {self.gs.drag} drag, "
                  f"{how}", flush=True)  # fmt: skip

    def set_force_scale(self) -> None:
        """Rank 0: the third law's scale, the buoyancy of every grain immersed."""
        g_abs = float(np.linalg.norm(self.gravity))
        self.force_scale = self.case.fluid.density * g_abs * float(np.pi * (self.g.r**2).sum())

    def exchange_summary(self) -> dict:
        """Rank 0: the last exchange's columns of metrics.csv (a restart keeps only these)."""
        if self.ex is None:
            return dict(getattr(self, "_summary", {"eps_overshoot": 0, "beta_m_max": 0.0}))
        return {"eps_overshoot": self.ex.overshoot,
                "beta_m_max": float(self.ex.beta_m.max(initial=0.0))}  # fmt: skip

    @property
    def immersed(self) -> float:
        """Rank 0: the grains' area inside this step's mesh (0 before the first projection)."""
        return float(self.ex.volume.sum()) if self.ex is not None else 0.0

    def settle(self, walls: WallSet) -> None:
        """Pack the grains under gravity with the walls held, before t = 0 (dry)."""
        if not self.gs.settle or not self.root:
            return
        ts, ns = settle_grains(self.case, self.g, walls, self.timer, self.comm)
        how = f"settled in {ts:.3g} s ({ns} steps)" if ns else "held at rest by static forces"
        print(f"  grains {how}", flush=True)
        # at rest the contacts carry the grains' weight: F_c^0 of eq (20)
        self.f_contact = -self.g.m[:, None] * self.gravity

    def project(self, parts, tri, dt: float, vmap, qmap, solver) -> None:
        """Project the grains on this step's mesh and set the solver's exchange fields."""
        with self.timer("coupling"):
            f = None
            if self.root:
                g = self.g
                self.ex = grain_exchange(
                    g.y,
                    g.r,
                    g.m,
                    g.v,
                    self.f_contact,
                    parts.x,
                    tri.cells,
                    parts.u,
                    self.case.fluid.density,
                    self.case.fluid.viscosity,
                    dt,
                    self.gravity,
                    eps_min=self.gs.eps_min,
                    scheme=self.gs.drag,
                    closure=self.closure,
                    age=self.age,
                )
                self.age = np.where(self.ex.volume > 0, self.age + dt, 0.0)
                f = self.ex.fields
            for names, m in ((("eps", "K", "phi", "phi_c", "kappa"), qmap),
                             (("v_hat", "q", "v"), vmap)):  # fmt: skip
                m.to_functions([f[k] for k in names] if f else None,
                               [solver.fields[k] for k in names])  # fmt: skip

    def advance(self, parts, tri, u_new: np.ndarray, p_new: np.ndarray, t: float, dt: float,
                walls: WallSet) -> None:  # fmt: skip
        """Rank 0: the fluid force on each grain from the solved u, p, Newton's third law
        checked against what the fluid received, then the NSCD step from t to t + dt."""
        g = self.g
        surface = tri.edges[tri.colours == Boundary.FREE_SURFACE]
        F, imbalance, self.f_contact, self.info = step_grains_in_fluid(
            g, self.ex, parts.x, tri.cells, parts.u, u_new, p_new, t, dt, self.gravity, walls,
            self.law, self.gs.substep_fraction, self.timer, self.force_scale, surface,
        )  # fmt: skip
        self.balance = max(self.balance, imbalance)
        if not np.isfinite(g.y).all() or not np.isfinite(g.v).all():
            raise SimulationError(f"t = {t + dt:.6g} s: non-finite grain state")
        self.f_fluid = F

    def metrics(self, parts, tri, mesh_area: float, walls: WallSet) -> dict:
        """Grain columns of metrics.csv (computed on rank 0, the same on every rank)."""
        row = None
        if self.root:
            g, gs, mc = self.g, self.gs, self.case.metrics
            ov = mesh_overlaps(g.y, g.r, parts.x, tri.cells)
            immersed = float(ov.area.sum()) * self.closure.volume_factor
            bottom = g.y[:, 1] - g.r
            # the grain front: the furthest grain of the layer along the floor
            floor = bottom <= bottom.min() + mc.grain_front_layer * gs.radius
            info = self.info
            row = {
                "fluid_volume": mesh_area - immersed,
                "immersed_grain_area": immersed,
                "front_fluid_x": float(parts.x[tri.used, 0].max()),
                "front_grain_x": float((g.y[floor, 0] + g.r[floor]).max()),
                "grain_kinetic_energy": g.kinetic_energy(),
                "grain_max_speed": g.max_speed(),
                "max_overlap": grains_mod.max_overlap(g, walls),
                "contacts": info.contacts.count if info and info.contacts else 0,
                "substeps": info.substeps if info else 0,
                "dem_iterations": info.iterations if info else 0,
                "dem_converged": int(info.converged) if info else 1,
                "third_law_error": self.balance,
                **self.exchange_summary(),
            }
            if mc.front_length > 0:
                row["Z_grain"] = (row["front_grain_x"] - mc.front_origin) / mc.front_length
        row = self.comm.bcast(row, root=0)
        self.balance = 0.0
        if self.volume0 is None:
            self.volume0 = row["fluid_volume"]
        row["fluid_volume_change"] = row["fluid_volume"] / self.volume0 - 1.0
        return row

    def write(self, t: float):
        """Rank 0: one VTP of the discs in the grains series; returns (centres, radii)."""
        g = self.g
        if self.series is not None:
            with self.timer("output"):
                write_disc_frame(self.series, self.out, t, g, fluid_force=self.f_fluid)
        return g.y, g.r

    def save(self, t: float) -> None:
        """Rank 0: grains_final.npz, the state at the end of the run."""
        g = self.g
        np.savez(self.out / "grains_final.npz", y=g.y, v=g.v, w=g.w, r=g.r, m=g.m, t=t)
