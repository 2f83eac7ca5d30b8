// Nusselt-disk geometry of the non-separable lobes (d'Eon, Marschner & Hanika 2014 §2.2-2.5;
// src/fiberlab/lobes/nusselt.py, models/nusselt_parts.py; docs/theory.md §7, docs/nonseparable.md).
//
// A direction relative to a normal is (x, y) in the Nusselt disk (x along the fiber axis, y across,
// z = sqrt(1 - x^2 - y^2)). An arrival direction at offset h is (sin theta_i, h cos theta_i). Each
// lobe's exit map is a list of steps: rotations Q(+-alpha_k) to and from the tilted micro-normal
// (n_s toward +x: the paper's printed maps with alpha -> -alpha, §6.13), mirrors (-1) and
// refractions (dilations by -1/eta, -eta; a dilation out of the disk is total internal
// reflection). The exact derivatives dx/dalpha_k are chained alongside (forward mode, §2.2).
//
//   theta_cone = asin x_p          (-sign(theta_i) pi/2 under TIR or |x_p| > 1, §7.2)
//   sqrt(v_p)  = (beta / sqrt 2) ||dx_p / dalpha|| / max(cos theta_cone, sqrt(sigma_x / 2))   (§7.3)
#pragma once

#include <limits>

#include "core.hpp"

namespace fiberlab {

template <typename Float> struct NusseltExit {
    Float x, y;
    Float dx[4] = {0, 0, 0, 0};   ///< d x_p / d alpha_k, k = 1 .. p + 1 (p <= 2)
    bool tir = false;
};

template <typename Float> class NusseltMaps {
  public:
    /// x_p(theta_i, h; alpha) with its gradient, every interface tilted by alpha (exit_x_and_gradient)
    static NusseltExit<Float> exit(int p, Float theta_i, Float h, Float alpha, Float eta) {
        NusseltExit<Float> e;
        e.x = std::sin(theta_i);
        e.y = h * std::cos(theta_i);
        if (p == 0) {   // R[a] = Q(-a, -Q(a, v))
            rotate(e, alpha, 1, 0); scale(e, -1, false); rotate(e, -alpha, -1, 0);
            return e;
        }
        // T[a1] = Q(a, -Q(a, v)/eta), then (P R'[a_k])^(p-1), then P T'[a_{p+1}] = Q(-a, -Q(-a, v) eta)
        rotate(e, alpha, 1, 0); scale(e, Float(-1) / eta, true); rotate(e, alpha, 1, 0);
        for (int k = 1; k < p; ++k) {
            scale(e, -1, false);
            rotate(e, -alpha, -1, k); scale(e, -1, false); rotate(e, alpha, 1, k);
        }
        scale(e, -1, false);
        rotate(e, -alpha, -1, p); scale(e, -eta, true); rotate(e, -alpha, -1, p);
        return e;
    }

    /// theta_cone,p and v_p (derived widths, variance_derived with the width tilt ``width_alpha``)
    static void geometry(int p, Float theta_i, Float h, Float alpha, Float width_alpha, Float eta, double beta,
                         Float& cone, Float& v) {
        NusseltExit<Float> e = exit(p, theta_i, h, alpha, eta);
        bool grazing = e.tir || std::abs(e.x) > 1;
        cone = grazing ? Float(theta_i >= 0 ? -0.5 * Pi : 0.5 * Pi) : std::asin(clamp(e.x, Float(-1), Float(1)));
        if (width_alpha != alpha) e = exit(p, theta_i, h, width_alpha, eta);
        Float g2 = 0;
        for (int k = 0; k <= p; ++k) g2 += e.dx[k] * e.dx[k];
        Float sigma_x = Float(beta / std::sqrt(2.0)) * std::sqrt(g2);
        Float cos_cone = e.tir ? Float(0) : std::sqrt(std::max(1 - e.x * e.x, Float(0)));
        Float cos_eff = std::max(cos_cone, std::max(std::sqrt(Float(0.5) * sigma_x), Float(TinyDenominator)));
        Float s = sigma_x / cos_eff;
        v = std::min(std::max(s * s, Float(0)), Float(10));   // capped at MAX_VARIANCE
    }

  private:
    static Float nz(Float x, Float y) { return std::sqrt(std::max(1 - x * x - y * y, Float(0))); }
    /// Q(angle): x' = x cos - z sin, its Jacobian chained into the tangents (rotate_jacobian)
    static void rotate(NusseltExit<Float>& e, Float angle, int sign, int k) {
        Float s = std::sin(angle), c = std::cos(angle), z = nz(e.x, e.y), zs = std::max(z, Float(1e-6));
        Float d_a = -z * c - e.x * s, d_x = c + (e.x / zs) * s;
        for (int j = 0; j < 4; ++j) e.dx[j] = d_x * e.dx[j] + (j == k ? Float(sign) * d_a : Float(0));
        // d y / d alpha stays 0 through rotations (the y row of the Jacobian is (0, 0, 1)) and scales;
        // dy only enters through d_y * dy, which is therefore 0
        e.x = e.x * c - z * s;
    }
    static void scale(NusseltExit<Float>& e, Float f, bool refraction) {
        e.x *= f;
        e.y *= f;
        for (auto& d : e.dx) d *= f;
        if (refraction) {
            Float r2 = e.x * e.x + e.y * e.y;
            if (r2 > 1 + 16 * std::numeric_limits<Float>::epsilon() / 2) e.tir = true;
        }
    }
};

/// h_from_phi_tt: invert Phi(1, h; eta') = phi (mod 2 pi) by a safeguarded Newton solve in
/// gamma_i (12 steps); an azimuth TT cannot reach returns the nearer end h = +-1 (§7.4).
template <typename Float> struct TTSolve {
    static void f_df(Float gamma, Float ep, Float& f, Float& df) {
        Float s = std::sin(gamma), c = std::cos(gamma);
        f = 2 * std::asin(clamp(s / ep, Float(-1), Float(1))) - 2 * gamma + Float(Pi);
        df = 2 * c / std::sqrt(std::max(ep * ep - s * s, Float(TinyDenominator))) - 2;
    }
    static void target_edge(Float phi, Float ep, Float& target, Float& edge) {
        target = phi - Float(TwoPi) * std::floor(phi * Float(0.5 / Pi));
        edge = 2 * std::asin(clamp(1 / ep, Float(-1), Float(1)));
    }
    static Float edges(Float h, Float target, Float edge) {
        if (target <= edge) h = 1;
        if (target >= Float(TwoPi) - edge) h = -1;
        return h;
    }
    static Float gamma_exact(Float phi, Float ep) {
        Float target, edge;
        target_edge(phi, ep, target, edge);
        Float lo = Float(-0.5 * Pi), hi = Float(0.5 * Pi);
        Float gamma = clamp((Float(Pi) - target) / (2 - 2 / ep), lo, hi);
        for (int i = 0; i < 12; ++i) {
            Float f, df;
            f_df(gamma, ep, f, df);
            f -= target;
            if (f > 0) lo = gamma; else hi = gamma;
            Float nw = gamma - f / df;
            gamma = (nw >= lo && nw <= hi) ? nw : Float(0.5) * (lo + hi);
        }
        return gamma;
    }
};

/// TTInverse: h(phi) of TT from a bilinear guess of the exact solve on (1025 x 65) nodes in
/// (phi in [0, 2 pi], cos theta_d in [0, 1]) and 2 Newton steps (float64; 1 in float32), the
/// last step's sine by its Taylor series to d^3 (lobes/nusselt.py TTInverse).
class TTInverse {
  public:
    static constexpr int NPhi = 1025, NCos = 65;
    explicit TTInverse(double eta) : eta_(eta), table_(size_t(NPhi) * NCos) {
        // gamma_i of the exact inverse at every node, by Newton steps continued along each row from
        // the previous node, to 1e-10 (a start for h(), whose 2 Newton steps square what is left:
        // the guess's own error, ~1e-4 from the bilinear read, dominates)
        for (int k = 0; k < NCos; ++k) {
            double c = double(k) / (NCos - 1), ep = eta_perp(eta, std::acos(c));
            double gamma = 0.5 * Pi;
            bool have = false;
            for (int j = 0; j < NPhi; ++j) {
                double t = j == NPhi - 1 ? std::nextafter(TwoPi, 0.0) : TwoPi * j / (NPhi - 1);
                double target, edge;
                TTSolve<double>::target_edge(t, ep, target, edge);
                double out;
                if (target <= edge || target >= TwoPi - edge) {
                    out = target <= edge ? 0.5 * Pi : -0.5 * Pi;
                    have = false;
                } else {
                    if (!have) gamma = TTSolve<double>::gamma_exact(t, ep);
                    for (int i = 0; i < 8; ++i) {
                        double f, df;
                        TTSolve<double>::f_df(gamma, ep, f, df);
                        double step = (f - target) / df;
                        gamma = clamp(gamma - step, -0.5 * Pi, 0.5 * Pi);
                        if (std::abs(step) < 1e-10) break;
                    }
                    out = gamma;
                    have = true;
                }
                table_[size_t(k) * NPhi + j] = out;
            }
        }
    }
    template <typename Float> Float h(Float phi, Float theta_d) const {
        Float ep = eta_perp(Float(eta_), theta_d), target, edge;
        TTSolve<Float>::target_edge(phi, ep, target, edge);
        Float tj = target * Float((NPhi - 1) / TwoPi), tk = clamp(std::abs(std::cos(theta_d)), Float(0), Float(1)) * Float(NCos - 1);
        int jf = cell_index(tj, NPhi - 2), kf = cell_index(tk, NCos - 2);
        Float fu = tj - Float(jf), fk = tk - Float(kf);
        size_t idx = size_t(kf) * NPhi + size_t(jf);
        Float g00 = Float(table_[idx]), g01 = Float(table_[idx + 1]), g10 = Float(table_[idx + NPhi]), g11 = Float(table_[idx + NPhi + 1]);
        Float a = g00 + fu * (g01 - g00), b = g10 + fu * (g11 - g10);
        Float gamma = a + fk * (b - a), start = gamma, step = 0;
        int steps = sizeof(Float) == 4 ? 1 : 2;
        for (int i = 0; i < steps; ++i) {
            Float f, df;
            TTSolve<Float>::f_df(gamma, ep, f, df);
            Float nw = clamp(gamma - (f - target) / df, Float(-0.5 * Pi), Float(0.5 * Pi));
            start = gamma;
            step = nw - gamma;
            gamma = nw;
        }
        Float s = std::sin(start), c = std::cos(start);
        Float hh = s + step * (c + step * (s * Float(-0.5) + step * (c * Float(-1.0 / 6.0))));
        return TTSolve<Float>::edges(hh, target, edge);
    }

  private:
    double eta_;
    std::vector<double> table_;
};

}  // namespace fiberlab
