"""Stage ``solid``: the elastic–plastic solid rows (eqs. 9–11) as up to three passes of the pair
layer — the inverse kernel-gradient metric M⁻¹ (when a correction is declared), the velocity
gradient alone (when Π acts on reconstructed jumps, which need every neighbour's gradient), and
the momentum, continuity and velocity gradient.

Eq. 9 (continuity), eq. 10 (momentum with the deviatoric stress, as printed:
−(P_a/ρ_a² + P_b/ρ_b²) δ + (τ_a + τ_b)/(ρ_a ρ_b) − Π_ab δ, plus the artificial stress
f_ab^n (R_a + R_b) of Gray et al. 2001 when declared), the velocity gradient
∂v^α/∂x^β|_a = Σ_b (m_b/ρ_b)(v_b − v_a)^α ∂W_ab/∂x_a^β, and the stress rate of eq. 11.
Every pair term is antisymmetric in (a, b), so solid–solid pairs conserve linear momentum.

Neighbour phases: the momentum sums and the continuity see the solid and support only (the
fluid's force is stage ``interface``'s, a rigid abrasive's eq. 23's); the velocity gradient and M
see the solid, the support and — with water in the scene — the fluid, so that the work of the
interface's deviatoric traction is matched by the elastic energy. The solid's density does not see
the fluid: the copper's EOS is ~60× stiffer than the water's (ρc² 139 against 2.2 GPa), so with the
fluid in its continuity the water film's particle-scale coverage noise, advected past the surface
at 200 m/s, became ±0.1–0.6 % of density, ±100–500 MPa of pressure in the copper's top row, and
pushed surface particles out of it (measured in awj_impact; stage interface's docstring). The
interface's pressure is then the fluid's alone, whose work its own continuity matches.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import fluid, neighbors, pairs, solid
from ..kernels import get_kernel
from .common import SOLID_PHASES, make_solid_pressure


def active(cfg) -> bool:
    return cfg.physics.solid is not None


def _gradient_terms(vol_k, geom, dv):
    """Per-pair terms of L^{αβ} = ∂v^α/∂x^β = −Σ_b V_b (v_a − v_b)^α x_ab^β F_ab (xx, xy, yx, yy)."""
    wv = -vol_k * geom.grad
    return [wv * dv[0] * geom.dx[0], wv * dv[0] * geom.dx[1], wv * dv[1] * geom.dx[0], wv * dv[1] * geom.dx[1]]


def _x_grad_x(grad, x, y):
    """x_ab·L x_ab [R, K] for a velocity gradient (xx, xy, yx, yy), each [R, 1] or [R, K]."""
    return x * (grad[0] * x + grad[1] * y) + y * (grad[2] * x + grad[3] * y)


def _corrected(lxx, lxy, lyx, lyy, minv_a):
    """Bonet & Lok (1999): L ← L M⁻¹, exact for a linear velocity field also where the kernel
    support is cut by a free surface."""
    ixx, ixy, iyy = minv_a[:, 0], minv_a[:, 1], minv_a[:, 2]
    return (lxx * ixx + lxy * ixy, lxx * ixy + lxy * iyy, lyx * ixx + lyy * ixy, lyx * ixy + lyy * iyy)


def make(cfg):
    """``stage(params, state, nbrs, rates) -> rates``: adds the solid rows' acceleration and
    density rate and sets ``rates.solid`` (stress rate, AV heat)."""
    sm = cfg.physics.solid
    kernel = get_kernel(cfg.kernel)
    pressure_fn = make_solid_pressure(cfg)
    h, dim = cfg.h, cfg.dim
    s0, s1 = cfg.solid_range
    rows = tuple(p for p in SOLID_PHASES if p in cfg.phases)
    n_as = sm.artificial_stress_exponent
    recon = sm.av_reconstruction and sm.artificial_viscosity
    correct = sm.gradient_correction or sm.corrected_momentum
    kin_phases = SOLID_PHASES + (("fluid",) if cfg.n_fluid else ())
    with jax.ensure_compile_time_eval():
        w_dx = float(kernel.w(cfg.dx * cfg.dx, h, dim))  # W(Δp), Δp = the initial spacing
    eta_crit = cfg.dx / h  # the lattice spacing in units of h (solid.reconstructed_approach)

    def kinematic_volume(blk):
        """V_b of the continuity and the velocity gradient (solid and, with water, fluid b)."""
        return blk.mass(kin_phases) / blk.col("rho")

    def metric_terms(blk):
        """M^{γβ} = Σ_b V_b (x_b − x_a)^γ ∂W/∂x_a^β (xx, xy, yy; = I under a full support)."""
        geom = blk.geom
        wv = kinematic_volume(blk) * geom.grad
        return [-wv * geom.dx[0] * geom.dx[0], -wv * geom.dx[0] * geom.dx[1], -wv * geom.dx[1] * geom.dx[1]]

    def metric_finish(_, sums):
        """M⁻¹ (xx, xy, yy); a particle with too few neighbours (det M ≤ 0.05) keeps M⁻¹ = I."""
        mxx, mxy, myy = sums
        det = mxx * myy - mxy * mxy
        ok = det > 0.05
        inv_det = jnp.where(ok, 1.0 / jnp.where(ok, det, 1.0), 1.0)
        return (jnp.where(ok, myy * inv_det, 1.0), jnp.where(ok, -mxy * inv_det, 0.0),
                jnp.where(ok, mxx * inv_det, 1.0))

    def gradient_terms(blk):
        """The velocity gradient alone (the reconstruction needs every neighbour's)."""
        return _gradient_terms(kinematic_volume(blk), blk.geom, blk.dv)

    def gradient_finish(rows_, sums):
        return _corrected(*sums, rows_["minv"]) if sm.gradient_correction else sums

    def momentum_terms(sp):
        c0 = sp.eos.c0

        def terms(blk):
            geom, dv, idx = blk.geom, blk.dv, blk.idx
            r = blk.rows
            rho_a, prho_a, trho_a, ras_a, minv_a, grad_a = (r["rho"], r["prho"], r["trho"], r["ras"],
                                                            r["minv"], r["grad"])
            rho_b = blk.col("rho")
            m_b = blk.mass(SOLID_PHASES)
            vol_k = kinematic_volume(blk)
            # eq. 9 over the solid neighbours only (× ρ_a after the sum; see the module docstring)
            cont, v_dot_x = fluid.continuity_terms(m_b / rho_b, geom, dv)
            l_terms = [] if recon else _gradient_terms(vol_k, geom, dv)
            # eq. 10 split into the a- and b-particle parts A_ab, B_ab of its bracket:
            # dv_a/dt = Σ_b m_b (A_ab + B_ab) · ∇_a W_ab (+ Π and artificial stress, uncorrected)
            inv_rho_a = (1.0 / rho_a)[:, None]
            inv_rho_b = 1.0 / rho_b
            a_xx = -prho_a[:, None] + trho_a[:, 0:1] * inv_rho_b
            a_yy = -prho_a[:, None] + trho_a[:, 1:2] * inv_rho_b
            a_xy = trho_a[:, 2:3] * inv_rho_b
            b_xx = -blk.col("prho") + blk.col("trho_xx") * inv_rho_a
            b_yy = -blk.col("prho") + blk.col("trho_yy") * inv_rho_a
            b_xy = blk.col("trho_xy") * inv_rho_a
            e_xx = jnp.zeros_like(b_xx)
            e_yy = e_xy = e_xx
            heat_terms = []
            if sm.artificial_viscosity:
                factors = fluid.pair_factors(geom, rho_a, rho_b, h)
                if recon:
                    g_a = _x_grad_x(tuple(grad_a[:, k:k + 1] for k in range(4)), *geom.dx)
                    g_b = _x_grad_x(tuple(blk.col(f"grad_{k}") for k in range(4)), *geom.dx)
                    # Π on the reconstructed jump (≤ 0, and 0 unless the pair approaches: the heat
                    # below, Π's work, stays ≥ 0)
                    v_rec = solid.reconstructed_approach(v_dot_x, g_a, g_b, geom.r2, h, eta_crit)
                    pi = fluid.artificial_viscosity(v_rec, factors, h, c0, sp.alpha, sp.beta)
                else:
                    pi = fluid.artificial_viscosity(v_dot_x, factors, h, c0, sp.alpha, sp.beta)
                e_xx, e_yy = e_xx - pi, e_yy - pi
                heat_terms = [0.5 * m_b * pi * v_dot_x * geom.grad]
            if sm.artificial_stress:
                fn = (kernel.w(geom.r2, h, dim) / w_dx) ** n_as
                e_xx = e_xx + fn * (ras_a[:, 0:1] + blk.col("ras_0"))
                e_yy = e_yy + fn * (ras_a[:, 1:2] + blk.col("ras_1"))
                e_xy = e_xy + fn * (ras_a[:, 2:3] + blk.col("ras_2"))
            gx, gy = geom.grad * geom.dx[0], geom.grad * geom.dx[1]  # ∇_a W_ab
            if sm.corrected_momentum:
                # each particle's stress acts through its own corrected gradient M⁻¹ ∇W: still
                # antisymmetric in (a, b), so linear momentum stays exact (angular momentum does not)
                ga_x = minv_a[:, 0:1] * gx + minv_a[:, 1:2] * gy
                ga_y = minv_a[:, 1:2] * gx + minv_a[:, 2:3] * gy
                ib = tuple(blk.col(f"minv_{k}") for k in range(3))
                gb_x, gb_y = ib[0] * gx + ib[1] * gy, ib[1] * gx + ib[2] * gy
            else:
                ga_x, ga_y, gb_x, gb_y = gx, gy, gx, gy
            ax_t = m_b * (a_xx * ga_x + a_xy * ga_y + b_xx * gb_x + b_xy * gb_y + e_xx * gx + e_xy * gy)
            ay_t = m_b * (a_xy * ga_x + a_yy * ga_y + b_xy * gb_x + b_yy * gb_y + e_xy * gx + e_yy * gy)
            return [ax_t, ay_t, cont] + l_terms + heat_terms

        return terms

    def momentum_finish(r, sums):
        rho_a, minv_a, grad_a = r["rho"], r["minv"], r["grad"]
        ax, ay, drho = sums[:3]
        drho = rho_a * drho
        heat = sums[-1] if sm.artificial_viscosity else jnp.zeros_like(rho_a)
        if recon:
            lxx, lxy, lyx, lyy = (grad_a[:, k] for k in range(4))
        else:
            lxx, lxy, lyx, lyy = sums[3:7]
            if sm.gradient_correction:
                lxx, lxy, lyx, lyy = _corrected(lxx, lxy, lyx, lyy, minv_a)
        return ax, ay, drho, lxx, lxy, lyx, lyy, heat

    metric_pass = pairs.PairPass("solid_metric", rows, kin_phases, metric_terms, metric_finish)
    gradient_pass = pairs.PairPass("solid_velocity_gradient", rows, kin_phases, gradient_terms, gradient_finish,
                                   row_fields=("minv",))
    momentum_fields = ("rho", "prho", "trho", "ras", "minv", "grad")

    def stage(params, state, nbrs, rates):
        sp = params.solid
        idx = neighbors.sph_part(nbrs).idx
        density, stress = state.density, state.solid.stress
        rho_s = density[s0:s1]
        p_s = pressure_fn(params, rho_s)
        inv_rho_s = 1.0 / rho_s
        prho = p_s * inv_rho_s * inv_rho_s
        t_rho = stress[:, :3] * inv_rho_s[:, None]  # τ/ρ (xx, yy, xy)
        cols = pairs.Columns(cfg, state.position, state.velocity, state.mass)
        cols.add("rho", density, 1.0).add_rows("prho", (s0, s1), prho)
        for k, name in enumerate(("trho_xx", "trho_yy", "trho_xy")):
            cols.add_rows(name, (s0, s1), t_rho[:, k])
        if sm.artificial_stress:
            r_as = solid.artificial_stress(-p_s + stress[:, 0], -p_s + stress[:, 1], stress[:, 2], rho_s,
                                           sp.as_epsilon)
            for k, r in enumerate(r_as):
                cols.add_rows(f"ras_{k}", (s0, s1), r)
        else:
            r_as = (jnp.zeros_like(rho_s),) * 3
        if correct:
            minv = jnp.stack(pairs.run_pass(cfg, kernel, metric_pass, cols, {}, idx), axis=1)
        else:
            minv = jnp.zeros((s1 - s0, 3), rho_s.dtype)
        if sm.corrected_momentum:
            for k in range(3):
                cols.add_rows(f"minv_{k}", (s0, s1), minv[:, k], fill=float(k != 1))
        if recon:
            grad_v = jnp.stack(pairs.run_pass(cfg, kernel, gradient_pass, cols, {"minv": minv}, idx), axis=1)
            for k in range(4):
                cols.add_rows(f"grad_{k}", (s0, s1), grad_v[:, k])
        else:
            grad_v = jnp.zeros((s1 - s0, 4), rho_s.dtype)
        values = dict(rho=rho_s, prho=prho, trho=t_rho, ras=jnp.stack(r_as, axis=1), minv=minv, grad=grad_v)
        momentum_pass = pairs.PairPass("solid_momentum", rows, kin_phases, momentum_terms(sp), momentum_finish,
                                       row_fields=momentum_fields)
        ax, ay, drho, lxx, lxy, lyx, lyy, heat = pairs.run_pass(cfg, kernel, momentum_pass, cols, values, idx)
        strain_rate = jnp.stack([lxx, lyy, 0.5 * (lxy + lyx)], axis=1)
        rotation = 0.5 * (lxy - lyx)
        stress_rate = solid.jaumann_rate(stress, strain_rate, rotation, sp.shear_modulus)  # eq. 11
        rates = rates.add_acc_rows(cfg, (s0, s1), jnp.stack([ax, ay], axis=1))
        rates = rates.add_drho_rows(cfg, (s0, s1), drho)
        return rates.replace(solid=rates.solid._replace(stress_rate=stress_rate, heat_rate=rates.solid.heat_rate + heat))

    return stage
