"""The fluid-grain force laws: the drag of eq (15) with its voidage, the void fraction each
grain's drag sees, and the self-mobility of a grain's own disturbance (unsteady Stokes, 2D)."""

from __future__ import annotations

import functools

import numpy as np

from pfemdem_fenicsx.coupling.overlaps import disc_lenses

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
    return disc_lenses(y, scale * r, r)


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
    if that is shorter: the force it applied further back acts on the fluid it has left
    (in a closed tank the walls take the older forcing's momentum; docs/coupling.md). At
    rest M is
    ln(1 + nu age / sigma2) / (8 pi eta), the slow growth of the Stokes paradox. The
    integral is taken with ``points`` Gauss-Legendre nodes in s = ln(1 + tau / t0), t0 the
    shorter of sigma2 / nu and sigma / slip (8 nodes: 6e-12 of the closed form at rest,
    ``tests/test_closure.py``)."""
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
