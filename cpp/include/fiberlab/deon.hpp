// The d'Eon family: S_p = M_p(theta_o; theta_cone,p, v_p) N_p(phi; theta_d) summed over the orders
// p = 0 .. P + 1 (src/fiberlab/models/lobe_sum.py ProductModel, lobe_parts.py; docs/deon2011.md,
// docs/nonseparable.md, docs/theory.md §1, §7), with the explicit sampler and its exact pdf
// (src/fiberlab/sampling/fixed_point.py; docs/sampling.md, docs/theory.md §8):
//
//   deon2011  d'Eon et al. 2011: every order's cone -(theta_i - s_p alpha) and width v_p constant
//   nonsep    d'Eon, Marschner & Hanika 2014: R, TT, TRT from the Nusselt-disk maps (R, TT depend
//             on phi through h), TRRT and above as deon2011
//   fiberlab2026  nonsep's R cone, TT and TRT cones from the shape tally (fiberlab2026.hpp), its own
//             lobe formula (lobes_2026); the same sampler with P = 4
//
//   R     M_0 N_R,  N_R = 1/4 |cos(phi/2)| F(eta, cos theta_d |cos(phi/2)|)          (§1.5)
//   p>=1  M_p N_p,  N_p from the AzimuthalTable (tables.hpp) or the h-quadrature      (§1.5)
//   rest  sum_{p=4..P} M_p N_p + M_{P+1}/(2 pi) 1/2 sum_k w_k sum_{p>P} A(p, h_k)        (§1.7)
#pragma once

#include <memory>

#include "fiberlab2026.hpp"
#include "nusselt.hpp"
#include "tables.hpp"

namespace fiberlab {

struct ProductOptions {
    int n_nodes = 70;     ///< Gauss-Legendre nodes of the h-integrals (the paper's 70)
    int max_order = 0;    ///< last explicit order P >= 3 of the rest lobe; 0: automatic (auto_max_order)
};

/// The sampler's proxy levels of |theta_i| (fixed_point.PROXY_LEVELS) and their edges.
struct ProxyLevels {
    static constexpr int K = 8;
    static constexpr double Level[K] = {0.0, 0.3, 0.6, 0.85, 1.05, 1.2, 1.35, 1.5};
    static constexpr int Nodes = 513;   ///< the proxy's piecewise-linear table in h
    template <typename Float> static int of(Float theta_i) {
        Float a = std::abs(theta_i);
        int q = 0;
        for (int k = 1; k < K; ++k)
            if (a >= Float(0.5 * (Level[k - 1] + Level[k]))) q = k;
        return q;
    }
};

template <typename Float = float> class ProductModel {
  public:
    static constexpr int SampleDimensions = 6;   ///< u = (u_h, u_p, u_g1, u_g2, u_m1, u_m2)
    enum Kind { DEon2011Kind, NonSepKind, FiberLab2026Kind };

    /// ``tables``: fiberlab2026's (FiberLab2026Kind only; its n_nodes and orders replace the options')
    ProductModel(Kind kind, const Material& m, const ProductOptions& opts = {},
                 std::shared_ptr<const FiberLab2026Tables> tables = nullptr)
        : kind_(kind), mat_(m), t26_(std::move(tables)) {
        m.check();
        const char* name = kind == DEon2011Kind ? "deon2011" : kind == NonSepKind ? "nonsep" : "fiberlab2026";
        ProductOptions o = opts;
        if (kind == FiberLab2026Kind) {
            if (!t26_) throw Error("fiberlab2026 needs its table file (fiberlab.cpp.export_tables)");
            t26_->check(m);
            o.n_nodes = t26_->n_nodes;
            o.max_order = 4;   // SAMPLED_ORDERS: the azimuthal table holds orders 1 .. 4
            reflection_ = std::make_unique<RoughReflection<Float>>(m.eta, m.beta, m.alpha, t26_->microfacets, t26_->r_nodes);
        }
        if (m.eta <= 1) throw Error(std::string(name) + " needs eta > 1");
        if (m.beta <= 0) throw Error(std::string(name) + " needs beta > 0 (its lobe widths are proportional to beta)");
        if (o.n_nodes < 2 || o.n_nodes > 2000) throw Error("n_nodes must be in [2, 2000]");
        if (o.max_order != 0 && (o.max_order < 3 || o.max_order > 500)) throw Error("max_order must be in [3, 500]");
        n_nodes_ = o.n_nodes;
        gauss_legendre(n_nodes_, x_, w_);
        RGB<double> mu{m.mu_a[0], m.mu_a[1], m.mu_a[2]};
        mu_ = mu;
        for (int c = 0; c < 3; ++c) muf_[c] = Float(mu[c]);
        P_ = o.max_order ? o.max_order : auto_max_order(m.eta, mu, n_nodes_);
        for (int p = 0; p <= P_ + 1; ++p) {
            v_.push_back(deon_std(p) * deon_std(p));
            width_.push_back(LongitudinalWidth(v_.back()));
            vn_.push_back(p == 0 ? 0.0 : p == 1 ? 0.5 * m.beta * m.beta : 2.0 * m.beta * m.beta);
        }
        build_pdf_tables();
        build_azimuthal_table();
        if (kind_ != DEon2011Kind) tt_ = std::make_unique<TTInverse>(m.eta);
    }

    int max_order() const { return P_; }
    const AzimuthalTable& table() const { return *table_; }

    // -- the lobe parts -------------------------------------------------------------------------

    /// d'Eon 2011's width sqrt(v_p) (lobe_parts.longitudinal_std): sqrt 2 beta for R; the p + 1
    /// interfaces' exit changes (eta - 1 per transmission, 2 eta per internal reflection) with a
    /// per-interface tilt std of beta / sqrt 2, in quadrature (§1.3).
    double deon_std(int p) const {
        double b = mat_.beta, e = mat_.eta;
        if (p == 0) return std::sqrt(2.0) * b;
        return b / std::sqrt(2.0) * std::sqrt(2.0 * (e - 1) * (e - 1) + (p - 1) * (2.0 * e) * (2.0 * e));
    }

    /// (theta_cone, v) of order p at (theta_i, phi): d'Eon's constant cone -(theta_i - s_p alpha),
    /// s = +2 (R), -1 (TT), -4 (p >= 2) (§1.4), or nonsep's Nusselt geometry for p <= 2 (§7.5) at
    /// the specular theta_d = -theta_i: R at h = -sin(phi/2) with its width linearised at alpha = 0,
    /// TT at h(phi) (TTInverse), TRT at h = 0; every v floored at V_MIN = 1e-8.
    void geometry(int p, Float ti, Float phi, Float& cone, Float& v) const {
        Float a = Float(mat_.alpha), eta = Float(mat_.eta);
        if (kind_ == FiberLab2026Kind && (p == 1 || p == 2)) {   // the shape tally's (TalliedCone)
            using R = FiberLab2026Tables::Row;
            cone = t26_->shape(p == 1 ? R::Cone1 : R::Cone2, ti, phi);
            Float sd = t26_->shape(p == 1 ? R::Sd1 : R::Sd2, ti, phi);
            v = std::max(sd * sd, Float(1e-8));
            return;
        }
        if (kind_ != DEon2011Kind && p <= 2) {
            Float h = p == 0 ? -std::sin(Float(0.5) * phi) : p == 1 ? tt_->h(phi, ti) : Float(0);
            NusseltMaps<Float>::geometry(p, ti, h, a, p == 0 ? Float(0) : a, eta, mat_.beta, cone, v);
            v = std::max(v, Float(1e-8));
            return;
        }
        double s = p == 0 ? 2.0 : p == 1 ? -1.0 : -4.0;
        cone = -(ti - Float(s * mat_.alpha));
        v = Float(v_[p]);
    }

    /// M_p(theta_o; theta_cone, v) of order p (§1.2); cos_o = cos theta_o
    Float Mp(int p, Float ti, Float to, Float phi, Float cos_o) const {
        Float cone, v;
        geometry(p, ti, phi, cone, v);
        if (kind_ != DEon2011Kind && p <= 2) return longitudinal(double(v), cone, to);
        return width_[p](cone, to, cos_o);   // d'Eon's constant width: its normalisation once
    }

    /// [M_0 .. M_{P+1}] at these angles
    void longitudinals(Float ti, Float to, Float phi, Float* M) const {
        Float cos_o = std::cos(to);
        for (int p = 0; p <= P_ + 1; ++p) M[p] = Mp(p, ti, to, phi, cos_o);
    }

    // -- eval -------------------------------------------------------------------------------------

    /// S(wi, wo) per steradian, RGB (ProductModel._table_lobes).
    RGB<Float> eval(const Vec3<Float>& wi, const Vec3<Float>& wo) const {
        if (!finite(wi) || !finite(wo)) return {};   // no direction: no scattering
        Float ti, pi_, to, po;
        angles(wi, ti, pi_);
        angles(wo, to, po);
        Float phi = po - pi_;   // not wrapped, as the Python eval
        Float M[MaxOrders];
        longitudinals(ti, to, phi, M);
        return lobes(ti, to, phi, M);
    }

    /// S per lobe (R, TT, TRT, TRRT, rest), RGB each: what the Python image's "lobe" axis holds.
    std::array<RGB<Float>, 5> eval_lobes(const Vec3<Float>& wi, const Vec3<Float>& wo) const {
        if (!finite(wi) || !finite(wo)) return {};
        Float ti, pi_, to, po;
        angles(wi, ti, pi_);
        angles(wo, to, po);
        Float phi = po - pi_;
        Float M[MaxOrders];
        longitudinals(ti, to, phi, M);
        std::array<RGB<Float>, 5> out{};
        lobes(ti, to, phi, M, &out);
        return out;
    }

    /// The lobes summed from the longitudinal functions M[0 .. P + 1] at these angles (and each
    /// lobe in ``per_lobe`` where given).
    RGB<Float> lobes(Float ti, Float to, Float phi, const Float* M, std::array<RGB<Float>, 5>* per_lobe = nullptr) const {
        if (kind_ == FiberLab2026Kind) return lobes_2026(ti, to, phi, M, per_lobe);
        Float theta_d = Float(0.5) * (to - ti), cos_d = std::cos(theta_d), eta = Float(mat_.eta);
        RGB<Float> S;
        Float r = M[0] * smooth_reflection_azimuth(phi, theta_d, eta);
        for (int c = 0; c < 3; ++c) S[c] = r;
        if (per_lobe) (*per_lobe)[0] = S;
        Float slow[MaxOrders];
        bool any_slow = false;
        Float x = AzimuthalTable::phi_coordinate(phi), rc = AzimuthalTable::row_coordinate(cos_d);
        for (int p = 1; p <= P_; ++p) {
            slow[p] = 0;
            if (table_->has(p)) {
                Float N[3];
                table_->lookup(p, x, rc, 0, 3, N);
                for (int c = 0; c < 3; ++c) {
                    Float s = M[p] * N[c];
                    S[c] += s;
                    if (per_lobe) (*per_lobe)[std::min(p, 4)][c] += s;
                }
            } else {
                slow[p] = M[p];
                any_slow = true;
            }
        }
        if (any_slow) {
            if (per_lobe) {   // one order at a time, into its lobe
                for (int p = 1; p <= P_; ++p) {
                    if (slow[p] == 0) continue;
                    Float one[MaxOrders] = {};
                    one[p] = slow[p];
                    RGB<Float> part{};
                    quadrature_orders(phi, theta_d, one, part);
                    for (int c = 0; c < 3; ++c) (*per_lobe)[std::min(p, 4)][c] += part[c];
                }
            }
            quadrature_orders(phi, theta_d, slow, S);
        }
        Float mt = M[P_ + 1] * Float(InvTwoPi);
        for (int c = 0; c < 3; ++c) {
            Float t = mt * tail(cos_d, c);
            S[c] += t;
            if (per_lobe) (*per_lobe)[4][c] += t;
        }
        return S;
    }

    // -- sampling (fixed_point.sample, scheme "explicit") --------------------------------------------

    /// 1. h = 2 u0 - 1; 2. the order p from the proxy P(p | h; q) (the attenuation at theta_d =
    /// -theta_i, |theta_i| rounded to its level q); 3. for p = 1 .. P the offset redrawn from the
    /// Gauss-Legendre nodes given p; 4. a Box-Muller Gaussian g for the azimuth; 5. theta_o from
    /// M_p, then phi = Phi(p, h; eta'(theta_d)) + sqrt(v_N,p) g (nonsep's TT: phi first, at theta_d =
    /// -theta_i, then theta_o from M_p(phi, .)). weight = S / pdf with pdf the density drawn.
    Sample<Float> sample(const Vec3<Float>& wi, const Float* u) const {
        if (!finite(wi) || !std::isfinite(u[0] + u[1] + u[2] + u[3] + u[4] + u[5])) return {};
        Float ti, phi_i;
        angles(wi, ti, phi_i);
        Float h = clamp(2 * u[0] - 1, Float(-1), Float(1));
        int q = ProxyLevels::of(ti);
        Float cdf = 0;
        int p = 0;
        for (int k = 0; k <= P_; ++k) {
            cdf += proxy(q, k, h);
            if (u[1] >= cdf) p = k + 1;
        }
        if (p >= 1 && p <= P_) h = node(q, p, node_uniform(h, q, p));
        Float g = std::sqrt(-2 * std::log(std::max(1 - u[2], Float(1e-30)))) * std::cos(Float(TwoPi) * u[3]);
        Float std_n = p >= 1 && p <= P_ ? Float(std::sqrt(vn_[p])) : Float(0);
        auto azimuth = [&](Float theta_d) {
            if (p == P_ + 1) return Float(TwoPi) * u[2] - Float(Pi);
            Float ep = eta_perp(Float(mat_.eta), theta_d);
            Float phi = Float(2 * p) * std::asin(clamp(h / ep, Float(-1), Float(1))) - 2 * std::asin(clamp(h, Float(-1), Float(1)))
                        + Float(p * Pi) + std_n * g;
            return wrap_pi(phi);
        };
        Float phi0 = azimuth(-ti), cone, v;
        geometry(p, ti, phi0, cone, v);
        Float theta_o = sample_longitudinal(u[4], u[5], double(v), cone);
        Float phi = azimuth_first(p) ? phi0 : azimuth(Float(0.5) * (theta_o - ti));
        Sample<Float> out;
        out.wo = direction(theta_o, phi_i + phi);
        RGB<Float> S;
        eval_and_pdf(wi, out.wo, S, out.pdf);
        for (int c = 0; c < 3; ++c) out.weight[c] = out.pdf > 0 ? S[c] / std::max(out.pdf, Float(TinyDenominator)) : Float(0);
        return out;
    }

    /// The density sample() draws (fixed_point.pdf_from_longitudinals, docs/sampling.md "Exact pdf"):
    ///   pdf = M_0 P(0 | h(phi)) cos(phi/2) / 4 + sum_{p=1..P} M_p Q_p(phi, theta_d,p) + M_{P+1} pi_{P+1} / (2 pi)
    Float pdf(const Vec3<Float>& wi, const Vec3<Float>& wo) const {
        RGB<Float> S;
        Float pd;
        eval_and_pdf(wi, wo, S, pd, false);
        return pd;
    }

    /// S and pdf from the same longitudinal functions (phi wrapped to [-pi, pi)).
    void eval_and_pdf(const Vec3<Float>& wi, const Vec3<Float>& wo, RGB<Float>& S, Float& pd, bool want_eval = true) const {
        S = {};
        pd = 0;
        if (!finite(wi) || !finite(wo)) return;
        Float ti, pi_, to, po;
        angles(wi, ti, pi_);
        angles(wo, to, po);
        Float phi = wrap_pi(po - pi_);
        Float M[MaxOrders];
        longitudinals(ti, to, phi, M);
        if (want_eval) S = lobes(ti, to, phi, M);
        int q = ProxyLevels::of(ti);
        Float theta_d = Float(0.5) * (to - ti), cos_d = std::cos(theta_d), cos_i = std::cos(ti);
        Float total = M[0] * proxy(q, 0, -std::sin(Float(0.5) * phi)) * Float(0.25) * std::max(std::cos(Float(0.5) * phi), Float(0));
        Float slow[MaxOrders];
        bool any_slow = false;
        Float x = AzimuthalTable::phi_coordinate(phi), rd = AzimuthalTable::row_coordinate(cos_d);
        Float ri = AzimuthalTable::row_coordinate(cos_i);
        for (int p = 1; p <= P_; ++p) {
            if (table_->has(p)) {
                Float Q;
                table_->lookup(p, x, azimuth_first(p) ? ri : rd, 3 + q, 1, &Q);
                total += M[p] * Q;
                slow[p] = 0;
            } else {
                slow[p] = M[p];
                any_slow = true;
            }
        }
        total += M[P_ + 1] * Float(mass_[q * (P_ + 2) + P_ + 1] * InvTwoPi);
        if (any_slow) {   // orders too narrow to tabulate: 1/2 sum_k w_k P(p|h_k; q) pi_p/nu_p D_p by quadrature
            Float ed = eta_perp(Float(mat_.eta), theta_d), es = eta_perp(Float(mat_.eta), -ti);
            for (int k = 0; k < n_nodes_; ++k) {
                Float hk = Float(x_[k]), gi = std::asin(hk);
                for (int p = 1; p <= P_; ++p) {
                    if (slow[p] == 0) continue;
                    Float ep = azimuth_first(p) ? es : ed;
                    Float shift = Float(2 * p) * std::asin(clamp(hk / ep, Float(-1), Float(1))) - 2 * gi + Float(p * Pi);
                    Float wq = Float(0.5 * w_[k] * node_weights_[(size_t(q) * n_nodes_ + k) * P_ + p - 1]);
                    total += wq * slow[p] * wrapped_gaussian(phi - shift, vn_[p]);
                }
            }
        }
        pd = total;
    }

  private:
    static constexpr int MaxOrders = 512;

    /// nonsep's TT geometry (fiberlab2026's TT and TRT) depends on phi alone: its azimuth is drawn
    /// first, at theta_d = -theta_i
    bool azimuth_first(int p) const { return (kind_ == NonSepKind && p == 1) || (kind_ == FiberLab2026Kind && (p == 1 || p == 2)); }

    /// fiberlab2026's lobes (FiberLab2026.lobes_2026): R the rough reflection integral; TT
    /// W M n_TT (the tallied density); TRT W M N_TRT(theta_d,TRT) x the tallied ratio (or the tallied
    /// density on an elliptical fiber); TRRT W M N_TRRT(theta_d,TRRT); rest W M_4 (uniform in phi).
    RGB<Float> lobes_2026(Float ti, Float to, Float phi, const Float* M, std::array<RGB<Float>, 5>* per_lobe) const {
        using R = FiberLab2026Tables::Row;
        const FiberLab2026Tables& t = *t26_;
        int j;
        Float f;
        t.dense_cell(ti, j, f);
        Float N[4][3];
        for (int p = 2; p <= 3; ++p) {   // d'Eon's N_p at the lobe's theta_d
            Float td = t.profile_theta_d(p, j, f);
            if (table_->has(p)) {
                table_->lookup(p, AzimuthalTable::phi_coordinate(phi), AzimuthalTable::row_coordinate(std::cos(td)), 0, 3, N[p]);
            } else {
                Float one[MaxOrders] = {};
                one[p] = 1;
                RGB<Float> q{};
                quadrature_orders(phi, td, one, q);
                for (int c = 0; c < 3; ++c) N[p][c] = q[c];
            }
        }
        Float n_tt = t.shape(R::N1, ti, phi);
        if (t.tallied_trt) {
            Float n_trt = t.shape(R::N2, ti, phi);
            for (int c = 0; c < 3; ++c) N[2][c] = n_trt;
        } else {
            Float ratio = t.shape(R::Ratio2, ti, phi);
            for (int c = 0; c < 3; ++c) N[2][c] *= ratio;
        }
        for (int c = 0; c < 3; ++c) N[1][c] = n_tt;
        Float r = (*reflection_)(ti, to, phi);
        std::array<RGB<Float>, 5> L{};
        RGB<Float> S;
        for (int c = 0; c < 3; ++c) {
            L[0][c] = r;
            for (int p = 1; p <= 3; ++p) L[p][c] = M[p] * (N[p][c] * t.weight(p, c, j, f));
            L[4][c] = M[4] * t.weight(4, c, j, f);
            S[c] = L[0][c] + L[1][c] + L[2][c] + L[3][c] + L[4][c];
        }
        if (per_lobe) *per_lobe = L;
        return S;
    }

    /// sum over the orders the table does not hold of M_p N_p, one pass over the h nodes
    void quadrature_orders(Float phi, Float theta_d, const Float* m, RGB<Float>& S) const {
        Float eta = Float(mat_.eta);
        Incidence<Float> in(eta, theta_d);
        for (int k = 0; k < n_nodes_; ++k) {
            SmoothFiber<Float> sf(in, Float(x_[k]), eta, muf_);
            Float hw = Float(0.5 * w_[k]);
            for (int p = 1; p <= P_; ++p) {
                if (m[p] == 0) continue;
                Float d = hw * m[p] * wrapped_gaussian(phi - sf.shift(p), vn_[p]);
                for (int c = 0; c < 3; ++c) S[c] += sf.A(p, c) * d;
            }
        }
    }

    /// the closed-form tail's energy, linear in cos theta_d on N_TAIL rows (AzimuthalTable.tail_at)
    Float tail(Float cos_d, int c) const {
        int k;
        Float f;
        AzimuthalTable::cell(clamp(cos_d, Float(0), Float(1)) * Float(TableRule::NTail - 1), TableRule::NTail, k, f);
        Float a = Float(tail_[c * TableRule::NTail + k]), b = Float(tail_[c * TableRule::NTail + k + 1]);
        return std::max(a + f * (b - a), Float(0));
    }

    /// One AzimuthalTable of 11 channels on the grids of the orders 1 .. P: channels 0 .. 2 hold N_p
    /// (node weights A(p, h_k; theta_d)), channels 3 .. 10 the sampler's Q_p of the eight proxy
    /// levels (node weights P(p | h_k; q) pi_p / nu_p): the two share every grid and Gaussian.
    /// And the closed-form tail's energy on N_TAIL rows in cos theta_d.
    void build_azimuthal_table() {
        std::vector<std::pair<int, double>> terms;
        for (int p = 1; p <= P_; ++p) terms.push_back({p, vn_[p]});
        const int K = ProxyLevels::K, n = n_nodes_;
        table_ = std::make_unique<AzimuthalTable>(mat_.eta, terms, 3 + K, n_nodes_,
            [this, K, n](int p, int k, const SmoothFiber<double>& sf, double* out) {
                for (int c = 0; c < 3; ++c) out[c] = sf.A(p, c);
                for (int q = 0; q < K; ++q) out[3 + q] = node_weights_[(size_t(q) * n + k) * P_ + p - 1];
            }, mu_);
        tail_.assign(3 * TableRule::NTail, 0.0);
        for (int r = 0; r < TableRule::NTail; ++r) {
            double cd = double(r) / (TableRule::NTail - 1);
            Incidence<double> in(mat_.eta, std::acos(cd));
            for (int k = 0; k < n_nodes_; ++k) {
                // F and T only (SmoothFiber without the angles of the shift)
                double h = x_[k], F = fresnel_dielectric(in.cos_t * std::sqrt(std::max(1 - h * h, 0.0)), mat_.eta);
                double sgt = clamp(h / in.eta_p, -1.0, 1.0), chord = 2 * std::sqrt(std::max(1 - sgt * sgt, 0.0)) * in.inv_cos_tt;
                for (int c = 0; c < 3; ++c) {
                    double T = std::exp(-mu_[c] * chord), om = 1 - F, denom = 1 - F * T;
                    double ratio = denom > 0 ? std::min(om / std::max(denom, TinyDenominator), 1.0) : 1.0;
                    double head = om * T;
                    for (int j = 1; j < P_ + 1; ++j) head *= F * T;
                    tail_[c * TableRule::NTail + r] += 0.5 * w_[k] * head * ratio;
                }
            }
        }
    }

    /// fixed_point.PdfTables: the proxy P(p | h; q) on 513 nodes in h per level (the channel means
    /// of A at theta_d = -level, normalised), the lobe masses pi_p, the node CDFs, the offset CDFs
    /// and the Q_p table (an AzimuthalTable whose channels are the levels, node weights
    /// P(p | h_k; q) pi_p / nu_p).
    void build_pdf_tables() {
        const int K = ProxyLevels::K, NH = ProxyLevels::Nodes, NP = P_ + 2, n = n_nodes_;
        const double dx = 2.0 / (NH - 1);
        proxy_.assign(size_t(K) * NP * NH, 0.0);
        const RGB<double> zero{0, 0, 0};
        for (int q = 0; q < K; ++q) {
            Incidence<double> in(mat_.eta, -ProxyLevels::Level[q]);
            for (int j = 0; j < NH; ++j) {
                double h = -1.0 + dx * j;
                SmoothFiber<double> sf(in, h, mat_.eta, mu_);
                std::vector<double> wv(NP);
                wv[0] = SmoothFiber<double>(in, h, mat_.eta, zero).F;
                for (int p = 1; p <= P_; ++p) wv[p] = (sf.A(p, 0) + sf.A(p, 1) + sf.A(p, 2)) / 3.0;
                wv[P_ + 1] = (sf.residual(P_ + 1, 0) + sf.residual(P_ + 1, 1) + sf.residual(P_ + 1, 2)) / 3.0;
                double total = 0;
                for (double a : wv) total += a;
                double inv = 1.0 / std::max(total, TinyDenominator);
                for (int p = 0; p < NP; ++p) proxy_[(size_t(q) * NP + p) * NH + j] = wv[p] * inv;
            }
        }
        mass_.assign(size_t(K) * NP, 0.0);
        for (int q = 0; q < K; ++q)
            for (int p = 0; p < NP; ++p) {
                const double* row = &proxy_[(size_t(q) * NP + p) * NH];
                double s = 0;
                for (int j = 0; j < NH; ++j) s += row[j];
                mass_[q * NP + p] = 0.5 * dx * (s - 0.5 * (row[0] + row[NH - 1]));
            }
        // the interpolant at the Gauss-Legendre nodes, node weights and CDFs
        node_weights_.assign(size_t(K) * n * P_, 0.0);
        node_cdf_.assign(size_t(K) * P_ * n, 0.0);
        offset_cdf_.assign(size_t(K) * P_ * NH, 0.0);
        for (int q = 0; q < K; ++q)
            for (int p = 1; p <= P_; ++p) {
                std::vector<double> wp(n);
                double nu = 0;
                for (int k = 0; k < n; ++k) {
                    wp[k] = interp_proxy(q, p, x_[k]) * w_[k];
                    nu += 0.5 * wp[k];
                }
                double mass = mass_[q * NP + p];
                double scale = nu > 0 ? mass / std::max(nu, 1e-300) : 0.0;
                double total = 2 * nu, cum = 0;
                for (int k = 0; k < n; ++k) {
                    node_weights_[(size_t(q) * n + k) * P_ + p - 1] = wp[k] / w_[k] * scale;
                    cum += wp[k];
                    node_cdf_[(size_t(q) * P_ + p - 1) * n + k] = total > 0 ? cum / std::max(total, 1e-300) : double(k + 1) / n;
                }
                node_cdf_[(size_t(q) * P_ + p - 1) * n + n - 1] = 1.0;
                const double* row = &proxy_[(size_t(q) * NP + p) * NH];
                double c = 0;
                double* oc = &offset_cdf_[(size_t(q) * P_ + p - 1) * NH];
                oc[0] = 0;
                for (int j = 1; j < NH; ++j) {
                    c += 0.25 * dx * (row[j] + row[j - 1]);
                    oc[j] = c / std::max(mass, 1e-300);
                }
            }
    }

    /// np.interp of the proxy table at h (the sampler's proxy at the quadrature nodes)
    double interp_proxy(int q, int p, double h) const {
        const int NH = ProxyLevels::Nodes;
        double t = (h + 1.0) * 0.5 * (NH - 1);
        int j = std::clamp(int(std::floor(t)), 0, NH - 2);
        double f = t - j;
        const double* row = &proxy_[(size_t(q) * (P_ + 2) + p) * NH];
        return row[j] + f * (row[j + 1] - row[j]);
    }

    /// the h-cell of P(p | h; q): its node j, the fraction f past it and the values a, b at its ends
    void proxy_cell(int q, int p, Float h, int& j, Float& f, Float& a, Float& b) const {
        const int NH = ProxyLevels::Nodes;
        AzimuthalTable::cell((clamp(h, Float(-1), Float(1)) + 1) * Float(0.5 * (NH - 1)), NH, j, f);
        const double* row = &proxy_[(size_t(q) * (P_ + 2) + p) * NH];
        a = Float(row[j]);
        b = Float(row[j + 1]);
    }

    /// P(p | h; q), linear in h (PdfTables.probabilities)
    Float proxy(int q, int p, Float h) const {
        int j;
        Float f, a, b;
        proxy_cell(q, p, h, j, f, a, b);
        return a + f * (b - a);
    }

    /// F_p(h) = 1/2 int_{-1}^{h} P(p | h') dh' / pi_p, the continuous offset's CDF given p
    Float node_uniform(Float h, int q, int p) const {
        const int NH = ProxyLevels::Nodes;
        int j;
        Float f, a, b;
        proxy_cell(q, p, h, j, f, a, b);
        Float c0 = Float(offset_cdf_[(size_t(q) * P_ + p - 1) * NH + j]);
        Float inv = Float(1.0 / std::max(mass_[q * (P_ + 2) + p], 1e-300));
        Float part = Float(1.0 / (NH - 1)) * f * (a + Float(0.5) * f * (b - a));
        return clamp(c0 + part * inv, Float(0), Float(OneMinusEps));
    }

    /// the node h_k drawn for order p at level q: the first whose CDF exceeds u
    Float node(int q, int p, Float u) const {
        const double* cdf = &node_cdf_[(size_t(q) * P_ + p - 1) * n_nodes_];
        int k = int(std::upper_bound(cdf, cdf + n_nodes_, double(u)) - cdf);
        return Float(x_[std::min(k, n_nodes_ - 1)]);
    }

    Kind kind_;
    Material mat_;
    int n_nodes_, P_;
    RGB<double> mu_;
    RGB<Float> muf_;
    std::vector<double> x_, w_, v_, vn_, tail_;
    std::vector<LongitudinalWidth> width_;
    std::unique_ptr<AzimuthalTable> table_;
    std::vector<double> proxy_, mass_, node_weights_, node_cdf_, offset_cdf_;
    std::unique_ptr<TTInverse> tt_;
    std::shared_ptr<const FiberLab2026Tables> t26_;
    std::unique_ptr<RoughReflection<Float>> reflection_;
};

/// d'Eon et al. 2011 (models/deon2011.py).
template <typename Float = float> struct DEon2011 : ProductModel<Float> {
    explicit DEon2011(const Material& m, const ProductOptions& o = {}) : ProductModel<Float>(ProductModel<Float>::DEon2011Kind, m, o) {}
};

/// fiberlab2026 (models/fiberlab2026/): built from the material and the table file the Python side writes.
template <typename Float = float> struct FiberLab2026 : ProductModel<Float> {
    FiberLab2026(const Material& m, std::shared_ptr<const FiberLab2026Tables> tables)
        : ProductModel<Float>(ProductModel<Float>::FiberLab2026Kind, m, {}, std::move(tables)) {}
    FiberLab2026(const Material& m, const std::string& table_file)
        : FiberLab2026(m, std::make_shared<const FiberLab2026Tables>(FiberLab2026Tables::read(table_file))) {}
};

/// The non-separable model of d'Eon, Marschner & Hanika 2014, derived widths (models/nonseparable.py).
template <typename Float = float> struct NonSep : ProductModel<Float> {
    explicit NonSep(const Material& m, const ProductOptions& o = {}) : ProductModel<Float>(ProductModel<Float>::NonSepKind, m, o) {}
};

}  // namespace fiberlab
