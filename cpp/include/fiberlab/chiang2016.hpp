// Chiang, Bitterli, Tappan, Burley 2016 as pbrt-v4 (HairBxDF) and Mitsuba 3 (hair) implement it,
// averaged over the offset h: fiberlab's far-field chiang2016 (src/fiberlab/models/chiang2016.py,
// docs/chiang2016.md, docs/theory.md §3). The anchor of cost for the other models.
//
//   S(wi, wo) = 1/2 int_{-1}^{1} [ sum_{p<3} M_p(theta_i', theta_o) A_p(h) N_p(phi - Phi(p, h))
//                                  + M_3(theta_i, theta_o) A_3(h) / (2 pi) ] dh
//
// h, the attenuation and Bravais' index belong to the arrival direction wi (fiberlab's omega_i =
// pbrt's wo = Mitsuba's si.wi), phi = phi_o - phi_i. The h-integral runs over the model's own
// Gauss-Legendre rule in gamma = asin h (quadrature()). M is always the exact M (the "accurate"
// Bessel option); the pbrt/Mitsuba truncated series are not ported.
#pragma once

#include "core.hpp"

namespace fiberlab {

/// pbrt's roughness mappings (§3.2) and their inversions from the Beckmann beta.
struct ChiangRoughness {
    static double poly_m(double b) { return 0.726 * b + 0.812 * b * b + 3.7 * std::pow(b, 20); }
    static double poly_n(double b) { return 0.265 * b + 1.194 * b * b + 5.372 * std::pow(b, 22); }
    template <typename Poly> static double invert(Poly poly, double target) {
        if (target <= 0) return 0;
        if (target >= poly(1.0)) return 1;
        double lo = 0, hi = 1;
        for (int i = 0; i < 200; ++i) {
            double mid = 0.5 * (lo + hi);
            (poly(mid) < target ? lo : hi) = mid;
        }
        return 0.5 * (lo + hi);
    }
    /// beta_m solves sqrt(v_0(beta_m)) = sqrt(2) beta, beta_n solves s(beta_n)/sqrt(pi/8) = sqrt(2) beta; both in [0.01, 1]
    static double beta_m(double beta) { return std::clamp(invert(poly_m, std::sqrt(2.0) * beta), 0.01, 1.0); }
    static double beta_n(double beta) { return std::clamp(invert(poly_n, std::sqrt(2.0) * beta), 0.01, 1.0); }
};

struct Chiang2016Options {
    double beta_m = 0;   ///< pbrt's longitudinal roughness in (0, 1]; 0: from the Beckmann beta
    double beta_n = 0;   ///< pbrt's azimuthal roughness in (0, 1]; 0: from the Beckmann beta
    int n_nodes = 0;     ///< h-quadrature points; 0: max(70, 10 ceil(1/s)), 200 when s > 0.3
};

template <typename Float = float> class Chiang2016 {
  public:
    static constexpr int SampleDimensions = 4;   ///< u = (u_h, u_lobe_and_azimuth, u_theta1, u_theta2)

    explicit Chiang2016(const Material& m, const Chiang2016Options& o = {}) : mat_(m) {
        m.check();
        if (!(m.eta > 1)) throw Error("chiang2016 needs eta > 1");
        if (o.beta_m < 0 || o.beta_m > 1 || o.beta_n < 0 || o.beta_n > 1) throw Error("beta_m, beta_n must be in (0, 1]");
        if (!(m.beta > 0) && (o.beta_m == 0 || o.beta_n == 0))
            throw Error("chiang2016 derives beta_m and beta_n from beta > 0; give beta > 0 or both beta_m and beta_n");
        if (o.n_nodes < 0 || o.n_nodes > (1 << 16)) throw Error("n_nodes must be in [1, 65536]");
        beta_m_ = o.beta_m > 0 ? o.beta_m : ChiangRoughness::beta_m(m.beta);
        beta_n_ = o.beta_n > 0 ? o.beta_n : ChiangRoughness::beta_n(m.beta);
        double b = ChiangRoughness::poly_m(beta_m_), v0 = b * b;   // §3.2: v_1 = v_0/4, v_2 = v_3 = 4 v_0
        v_ = {v0, 0.25 * v0, 4 * v0, 4 * v0};
        s_ = std::sqrt(Pi / 8.0) * ChiangRoughness::poly_n(beta_n_);
        norm_ = Float(logistic_cdf(Pi, s_) - logistic_cdf(-Pi, s_));
        int n = o.n_nodes > 0 ? o.n_nodes
                              : std::max({70, 10 * int(std::ceil(1.0 / s_)), s_ > 0.3 ? 200 : 0});
        build_quadrature(n);
        for (int c = 0; c < 3; ++c) mu_[c] = Float(m.mu_a[c]);
    }

    /// S(wi, wo) per steradian, RGB.
    RGB<Float> eval(const Vec3<Float>& wi, const Vec3<Float>& wo) const {
        RGB<Float> S;
        Float pdf;
        eval_and_pdf(wi, wo, S, pdf, true, false);
        return S;
    }

    /// The density with which sample() draws wo: the h-marginal of pbrt-v4's near-field pdf (§3.6)
    ///   pdf = sum_{p<3} M_p sum_k w_k P(p|h_k) N_p(phi - Phi(p, h_k)) + M_3/(2 pi) sum_k w_k P(3|h_k).
    Float pdf(const Vec3<Float>& wi, const Vec3<Float>& wo) const {
        RGB<Float> S;
        Float pdf;
        eval_and_pdf(wi, wo, S, pdf, false, true);
        return pdf;
    }

    /// pbrt-v4's sampler with h uniform (§3.6): h = 2 u0 - 1, lobe p from P(p | h) (channel means of
    /// A_p), theta_o exactly from M_p around the tilted cone, phi = Phi(p, h) + trimmed logistic
    /// (p < 3) or uniform (p = 3). Returns wo, weight = S / pdf and pdf = pdf(wi, wo).
    Sample<Float> sample(const Vec3<Float>& wi, const Float* u) const {
        if (!finite(wi) || !std::isfinite(u[0] + u[1] + u[2] + u[3])) return {};
        Float ti, phi_i;
        angles(wi, ti, phi_i);
        Float h = clamp(2 * u[0] - 1, Float(-1), Float(1));
        Incidence<Float> in(Float(mat_.eta), ti);
        SmoothFiber<Float> sf(in, h, Float(mat_.eta), mu_);
        Float P[4];
        lobe_pdf(sf, P);
        Float c0 = P[0], c1 = c0 + P[1], c2 = c1 + P[2], uc = u[1];
        int p = uc < c0 ? 0 : uc < c1 ? 1 : uc < c2 ? 2 : 3;
        Float lo = p == 0 ? Float(0) : p == 1 ? c0 : p == 2 ? c1 : c2;
        Float hi = p == 0 ? c0 : p == 1 ? c1 : p == 2 ? c2 : Float(1);
        Float ur = hi - lo > 0 ? (uc - lo) / (hi - lo) : Float(0);
        ur = clamp(ur, Float(UFloor), Float(OneMinusEps));
        Float theta_o = sample_longitudinal(u[2], u[3], v_[p], cone(p, ti));
        Float phi = p < 3 ? sf.shift(p) + sample_trimmed_logistic(ur, s_) : Float(TwoPi) * ur;
        Sample<Float> out;
        out.wo = direction(theta_o, wrap_pi(phi_i + wrap_pi(phi)));
        eval_and_pdf(wi, out.wo, out.weight, out.pdf, true, true);
        for (auto& w : out.weight) {
            w = out.pdf > 0 ? w / out.pdf : Float(0);
            w = std::isfinite(w) ? std::max(w, Float(0)) : Float(0);
        }
        return out;
    }

    /// eval and pdf in one pass over the h nodes (they share A_p and Phi).
    void eval_and_pdf(const Vec3<Float>& wi, const Vec3<Float>& wo, RGB<Float>& S, Float& pdf,
                      bool want_eval = true, bool want_pdf = true) const {
        S = {};
        pdf = 0;
        if (!finite(wi) || !finite(wo)) return;   // no direction: no scattering
        Float ti, pi_, to, po;
        angles(wi, ti, pi_);
        angles(wo, to, po);
        Float phi = po - pi_;
        Float eta = Float(mat_.eta);
        Incidence<Float> in(eta, ti);
        Float accS[3][3] = {}, restS[3] = {}, G[3] = {}, R = 0;
        for (size_t k = 0; k < hk_.size(); ++k) {
            SmoothFiber<Float> sf(in, hk_[k], eta, mu_);
            Float w = wk_[k], N[3];
            for (int p = 0; p < 3; ++p) N[p] = Np(phi, sf.shift(p)) * w;
            if (want_eval) {
                for (int p = 0; p < 3; ++p)
                    for (int c = 0; c < 3; ++c) accS[p][c] += sf.A(p, c) * N[p];
                for (int c = 0; c < 3; ++c) restS[c] += sf.residual(3, c) * w;
            }
            if (want_pdf) {
                Float P[4];
                lobe_pdf(sf, P);
                for (int p = 0; p < 3; ++p) G[p] += P[p] * N[p];
                R += P[3] * w;
            }
        }
        Float M[4];
        for (int p = 0; p < 4; ++p) M[p] = Mp(p, ti, to);
        for (int c = 0; c < 3; ++c) {
            S[c] = M[3] * Float(InvTwoPi) * restS[c];
            for (int p = 0; p < 3; ++p) S[c] += M[p] * accS[p][c];
        }
        Float out = M[3] * (R * Float(InvTwoPi));
        for (int p = 0; p < 3; ++p) out += M[p] * G[p];
        pdf = std::isfinite(out) ? std::max(out, Float(0)) : Float(0);
    }

    double beta_m() const { return beta_m_; }
    double beta_n() const { return beta_n_; }
    double azimuthal_scale() const { return s_; }
    int n_nodes() const { return int(hk_.size()); }

  private:
    /// pbrt's tilt (§3.5): the cone sits at -(theta_i + k_p alpha), k = -2, 1, 4 (R, TT, TRT), 0 (rest).
    Float cone(int p, Float ti) const {
        static constexpr double k[4] = {-2.0, 1.0, 4.0, 0.0};
        return -(ti + Float(k[p] * mat_.alpha));
    }
    /// M_p(theta_i', theta_o; v_p), the exact longitudinal function (§1.2)
    Float Mp(int p, Float ti, Float to) const { return longitudinal(v_[p], cone(p, ti), to); }
    /// N_p = the trimmed logistic of scale s around Phi(p, h) (§3.3)
    Float Np(Float phi, Float shift) const { return trimmed_logistic(wrap_pi(phi - shift), Float(s_), norm_); }
    /// A_p(h) for p < 3 and the closed-form sum of p >= 3 (§3.4)
    static Float Ap(const SmoothFiber<Float>& sf, int p, int c) { return p < 3 ? sf.A(p, c) : sf.residual(3, c); }
    /// pbrt-v4's lobe probabilities P(p | h) = Abar_p / sum_q Abar_q, Abar the channel mean
    void lobe_pdf(const SmoothFiber<Float>& sf, Float P[4]) const {
        Float total = 0;
        for (int p = 0; p < 4; ++p) {
            P[p] = (Ap(sf, p, 0) + Ap(sf, p, 1) + Ap(sf, p, 2)) * Float(1.0 / 3.0);
            total += P[p];
        }
        Float inv = total > 0 ? 1 / total : Float(0);
        for (int p = 0; p < 4; ++p) P[p] *= inv;
    }
    /// (h_k, w_k) with sum_k w_k g(h_k) ~ 1/2 int g dh: Gauss-Legendre in gamma = asin h (<= 70 nodes)
    /// or 10-point panels of width pi / panels (Chiang2016.quadrature in Python).
    void build_quadrature(int n) {
        std::vector<double> x, w, g, wg;
        if (n <= 70) {
            gauss_legendre(n, x, w);
            for (int i = 0; i < n; ++i) { g.push_back(0.5 * Pi * x[i]); wg.push_back(0.5 * Pi * w[i]); }
        } else {
            int panels = (n + 9) / 10;
            gauss_legendre(10, x, w);
            for (int j = 0; j < panels; ++j) {
                double e0 = -0.5 * Pi + Pi * j / panels, e1 = -0.5 * Pi + Pi * (j + 1) / panels;
                double half = 0.5 * (e1 - e0), mid = 0.5 * (e0 + e1);
                for (int i = 0; i < 10; ++i) { g.push_back(mid + half * x[i]); wg.push_back(half * w[i]); }
            }
        }
        for (size_t i = 0; i < g.size(); ++i) {
            hk_.push_back(Float(std::sin(g[i])));
            wk_.push_back(Float(0.5 * wg[i] * std::cos(g[i])));   // dh = cos gamma d gamma; 1/2 = pdf of h
        }
    }

    Material mat_;
    double beta_m_, beta_n_, s_;
    std::array<double, 4> v_;
    Float norm_;
    RGB<Float> mu_;
    std::vector<Float> hk_, wk_;
};

}  // namespace fiberlab
