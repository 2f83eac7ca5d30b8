// fiberlab2026's parts (src/fiberlab/models/fiberlab2026/, docs/fiberlab2026.md): the rough,
// tilted-scale cylinder's own R lobe and the dense tables the Python side assembles from the
// simulator's measurements, read from the file fiberlab.cpp.export_tables writes (docs/cpp.md
// "fiberlab2026 table file"). The model itself is ProductModel<Float> of kind FiberLab2026Kind
// (deon.hpp), which shares nonsep's explicit sampler.
//
//   S_R = 1/2 int D F G1(i) G1(o) / (4 |o.m| i.n_s) cos g dg               (lobes/rough_reflection.py)
//   S_p = W_p(theta_i) M_p(theta_o | phi) n_p(phi | theta_i),   p = TT .. rest  (models/fiberlab2026/model.py)
#pragma once

#include <cstdio>
#include <cstring>
#include <map>
#include <string>

#include "core.hpp"

namespace fiberlab {

// --- microfacets (src/fiberlab/microfacets.py; docs/theory.md §4.1, §4.1b) ---------------------

enum class Microfacets { Beckmann = 0, GGX = 1 };

/// Smith G1 = 1 / (1 + Lambda) with a = 1 / (beta tan theta_v), capped at 1e12 (Walter eqs. 27, 34)
template <typename Float> inline Float smith_g1(Float cos_v, double beta, Microfacets d) {
    Float c = clamp(cos_v, Float(0), Float(1));
    if (!(c > 0)) return 0;
    Float sin_v = std::sqrt(std::max(1 - c * c, Float(0))), denom = Float(beta) * sin_v;
    Float a = denom > Float(1e-12) * c ? c / std::max(denom, Float(TinyDenominator)) : Float(1e12);
    a = std::min(a, Float(1e12));
    Float g;
    if (d == Microfacets::GGX) {
        Float inv_a = 1 / std::max(a, Float(TinyDenominator));
        g = 2 / (1 + std::sqrt(1 + inv_a * inv_a));
    } else {
        Float inv = Float(0.5641895835477563) / std::max(a, Float(TinyDenominator));
        g = 2 / (1 + std::erf(a) + std::exp(-a * a) * inv);
    }
    return std::min(g, Float(1));
}

/// D(m) of cos theta_m, normalised so that int D cos dm = 1 (Walter eqs. 25, 33)
template <typename Float> inline Float ndf(Float cos_m, double beta, Microfacets d) {
    Float c = std::max(cos_m, Float(0));
    if (!(c > 0)) return 0;
    Float c2 = c * c, b2 = Float(beta * beta);
    if (d == Microfacets::GGX) {
        Float q = c2 * (b2 - 1) + 1;
        return b2 / (Float(Pi) * std::max(q * q, Float(TinyDenominator)));
    }
    Float tan2 = (1 - c2) / std::max(c2, Float(TinyDenominator));
    return std::exp(-tan2 / b2) / (Float(Pi) * b2 * std::max(c2 * c2, Float(TinyDenominator)));
}

/// S_R: single reflection off the rough, tilted scales integrated over the offset h (docs/
/// fiberlab2026.md §1.2, lobes/rough_reflection.rough_reflection_sc): an n-point Gauss-Legendre rule
/// in v over the arc where the path counts, tau = tan((g - g_m)/2) = sigma v / sqrt(1 - v^2) centred
/// on the half vector's azimuth g_m with sigma the peak's width (x 1.5).
template <typename Float> class RoughReflection {
  public:
    RoughReflection(double eta, double beta, double alpha, Microfacets d, int nodes)
        : eta_(eta), beta_(beta), sin_a_(std::sin(alpha)), cos_a_(std::cos(alpha)), tan_a_(std::tan(alpha)), d_(d) {
        gauss_legendre(nodes, x_, w_);
    }

    Float operator()(Float theta_i, Float theta_o, Float phi) const {
        phi = wrap_pi(phi);
        Float st_i = std::sin(theta_i), ct_i = std::cos(theta_i), st_o = std::sin(theta_o), ct_o = std::cos(theta_o);
        Float sp = std::sin(phi), cp = std::cos(phi);
        // the half vector of w_i = (st_i, ct_i, 0) and w_o = (st_o, ct_o cp, ct_o sp)
        Float wo[3] = {st_o, ct_o * cp, ct_o * sp}, h[3] = {st_i + wo[0], ct_i + wo[1], wo[2]};
        Float inv = 1 / std::sqrt(std::max(h[0] * h[0] + h[1] * h[1] + h[2] * h[2], Float(TinyDenominator)));
        Float m[3] = {h[0] * inv, h[1] * inv, h[2] * inv};
        Float i_m = st_i * m[0] + ct_i * m[1];
        Float fresnel = fresnel_dielectric(i_m, Float(eta_));
        Float jac = 1 / std::max(4 * std::abs(wo[0] * m[0] + wo[1] * m[1] + wo[2] * m[2]), Float(TinyDenominator));
        Float rho = std::sqrt(std::max(m[1] * m[1] + m[2] * m[2], Float(0))), g_m = std::atan2(m[2], m[1]);
        Float inv_rho = rho > 0 ? 1 / std::max(rho, Float(TinyDenominator)) : Float(0);
        Float c_m = rho > 0 ? m[1] * inv_rho : Float(1), s_m = m[2] * inv_rho;
        Float a = half_width(st_i, ct_i), b = half_width(st_o, ct_o);
        Float lo = std::max(-a, phi - b), hi = std::min(a, phi + b);
        if (!(hi > lo)) return 0;
        auto tau_of = [&](Float x) { return std::tan(Float(0.5) * clamp(wrap_pi(x - g_m), Float(-0.99 * Pi), Float(0.99 * Pi))); };
        Float tau_lo = tau_of(lo), tau_hi = tau_of(hi);
        Float sa = Float(sin_a_), ca = Float(cos_a_), curv = rho * ca;
        Float c0 = clamp(sa * m[0] + curv, Float(1e-6), Float(1));
        Float sigma = Float(0.5 * 1.5 * beta_) * std::sqrt(c0 * c0 * c0 / std::max(curv, Float(TinyDenominator)));
        sigma = clamp(sigma, Float(1e-6), Float(2));
        Float v_lo = tau_lo / std::sqrt(sigma * sigma + tau_lo * tau_lo), v_hi = tau_hi / std::sqrt(sigma * sigma + tau_hi * tau_hi);
        Float half = Float(0.5) * std::max(v_hi - v_lo, Float(0)), centre = Float(0.5) * (v_hi + v_lo);
        Float cti_a = ca * ct_i, sti_a = sa * st_i, cto_a = ca * ct_o, sto_a = sa * st_o;
        Float total = 0;
        for (size_t k = 0; k < x_.size(); ++k) {
            Float v = centre + Float(x_[k]) * half;
            Float r = 1 / std::sqrt(std::max((1 - v) * (1 + v), Float(1e-12)));
            Float tau = clamp(sigma * v * r, Float(-1), Float(1)), t2 = tau * tau, iv = 1 / (1 + t2);
            Float cd = (1 - t2) * iv, sd = 2 * tau * iv;
            Float cg = c_m * cd - s_m * sd, sg = s_m * cd + c_m * sd;
            Float cos_in = sti_a + cti_a * cg, cos_on = sto_a + cto_a * (cp * cg + sp * sg), cos_m = sa * m[0] + curv * cd;
            // Walter's density of the scattered direction: D |i.m| G1(i) G1(o) F J / |i.n_s|
            Float dens = ndf(cos_m, beta_, d_) * std::max(i_m, Float(0)) * smith_g1(cos_in, beta_, d_) *
                         smith_g1(cos_on, beta_, d_) * fresnel * jac / std::max(cos_in, Float(TinyDenominator));
            total += Float(2 * w_[k]) * (sigma * r * r * r) * iv * std::max(cg, Float(0)) * dens;
        }
        return Float(0.5) * half * total;
    }

  private:
    /// a(theta) = min(pi/2, acos(-tan alpha tan theta)): where the tilted scale faces a direction
    Float half_width(Float s, Float c) const {
        if (tan_a_ == 0.0) return Float(0.5 * Pi);
        return std::acos(clamp(Float(-tan_a_) * s / std::max(c, Float(TinyDenominator)), Float(0), Float(1)));
    }
    double eta_, beta_, sin_a_, cos_a_, tan_a_;
    Microfacets d_;
    std::vector<double> x_, w_;
};

/// The dense tables of one fiberlab2026 material, as fiberlab.cpp.export_tables writes them:
///   "FLB2026\0", u32 version (1), u32 array count, then per array: u32 name length, the name,
///   u32 ndim, u64 shape[ndim], the values as little-endian float64, C order.
/// Arrays: material (eta, beta, alpha, mu_a[3], microfacets 0/1, n_nodes, tallied_trt, r_nodes,
/// dense_nodes, shape_bins), lobe_weights (5, 3, dense_nodes), theta_d (4, dense_nodes), shapes
/// (7, dense_nodes, shape_bins) with rows cone1, sd1, cone2, sd2, n1, ratio2, n2.
struct FiberLab2026Tables {
    double eta = 0, beta = 0, alpha = 0;
    std::array<double, 3> mu_a{};
    Microfacets microfacets = Microfacets::Beckmann;
    int n_nodes = 70, r_nodes = 4, dense_nodes = 0, shape_bins = 0;
    bool tallied_trt = false;
    std::vector<double> lobe_weights, theta_d, shapes;
    enum Row { Cone1 = 0, Sd1, Cone2, Sd2, N1, Ratio2, N2 };

    static FiberLab2026Tables read(const std::string& path) {
        FILE* f = std::fopen(path.c_str(), "rb");
        if (!f) throw Error("cannot open the fiberlab2026 table file " + path);
        std::map<std::string, std::pair<std::vector<uint64_t>, std::vector<double>>> arrays;
        try {
            char magic[8];
            uint32_t version = 0, count = 0;
            if (std::fread(magic, 1, 8, f) != 8 || std::memcmp(magic, "FLB2026\0", 8) != 0) throw Error("not a fiberlab2026 table file: " + path);
            if (!read_u32(f, version) || version != 1) throw Error("unsupported fiberlab2026 table version in " + path);
            if (!read_u32(f, count) || count > 64) throw Error("corrupt fiberlab2026 table file " + path);
            for (uint32_t i = 0; i < count; ++i) {
                uint32_t len = 0, ndim = 0;
                if (!read_u32(f, len) || len > 64) throw Error("corrupt fiberlab2026 table file " + path);
                std::string name(len, '\0');
                if (std::fread(&name[0], 1, len, f) != len || !read_u32(f, ndim) || ndim > 4) throw Error("corrupt fiberlab2026 table file " + path);
                std::vector<uint64_t> shape(ndim);
                uint64_t size = 1;
                for (auto& d : shape) {
                    if (std::fread(&d, 8, 1, f) != 1 || d > (1u << 24)) throw Error("corrupt fiberlab2026 table file " + path);
                    size *= d;
                }
                if (size > (1u << 26)) throw Error("corrupt fiberlab2026 table file " + path);
                std::vector<double> data(size);
                if (size && std::fread(data.data(), 8, size, f) != size) throw Error("truncated fiberlab2026 table file " + path);
                arrays[name] = {shape, data};
            }
        } catch (...) {
            std::fclose(f);
            throw;
        }
        std::fclose(f);
        FiberLab2026Tables t;
        auto get = [&](const char* name, size_t size) -> std::vector<double>& {
            auto it = arrays.find(name);
            if (it == arrays.end() || it->second.second.size() != size) throw Error(std::string("fiberlab2026 table file lacks ") + name);
            return it->second.second;
        };
        const auto& mat = get("material", 13);
        t.eta = mat[0]; t.beta = mat[1]; t.alpha = mat[2];
        t.mu_a = {mat[3], mat[4], mat[5]};
        t.microfacets = mat[6] == 1 ? Microfacets::GGX : Microfacets::Beckmann;
        t.n_nodes = int(mat[7]); t.tallied_trt = mat[8] != 0; t.r_nodes = int(mat[9]);
        t.dense_nodes = int(mat[10]); t.shape_bins = int(mat[11]);
        if (t.dense_nodes < 2 || t.shape_bins < 2 || t.r_nodes < 1 || mat[12] != 4)
            throw Error("fiberlab2026 table file " + path + " has an unexpected layout");
        t.lobe_weights = get("lobe_weights", size_t(5) * 3 * t.dense_nodes);
        t.theta_d = get("theta_d", size_t(4) * t.dense_nodes);
        t.shapes = get("shapes", size_t(7) * t.dense_nodes * t.shape_bins);
        for (double v : t.lobe_weights) if (!std::isfinite(v)) throw Error("non-finite lobe weights in " + path);
        return t;
    }

    /// The table belongs to this material (the Python model's check_fiber).
    void check(const Material& m) const {
        auto same = [](double a, double b) { return std::abs(a - b) <= 1e-9 * std::max(1.0, std::abs(a)); };
        bool ok = same(m.eta, eta) && same(m.beta, beta) && same(m.alpha, alpha);
        for (int c = 0; c < 3; ++c) ok = ok && same(m.mu_a[c], mu_a[c]);
        if (!ok) throw Error("the fiberlab2026 table file was written for another material");
    }

    /// (node j, fraction) of theta_i on the dense nodes over [-pi/2, pi/2] (uniform_cell)
    template <typename Float> void dense_cell(Float theta_i, int& j, Float& f) const {
        Float t = (clamp(theta_i, Float(-0.5 * Pi), Float(0.5 * Pi)) + Float(0.5 * Pi)) * Float((dense_nodes - 1) / Pi);
        j = cell_index(t, dense_nodes - 2);
        f = t - Float(j);
    }
    /// W_p,c(theta_i) = E_p / int n_p dphi, linear in theta_i (weights_at)
    template <typename Float> Float weight(int lobe, int c, int j, Float f) const {
        const double* row = &lobe_weights[(size_t(lobe) * 3 + c) * dense_nodes];
        return Float(row[j]) + f * Float(row[j + 1] - row[j]);
    }
    /// theta_d at which lobe p = 0..3 takes its azimuthal profile (theta_d_at)
    template <typename Float> Float profile_theta_d(int p, int j, Float f) const {
        const double* row = &theta_d[size_t(p) * dense_nodes];
        return Float(row[j]) + f * Float(row[j + 1] - row[j]);
    }
    /// a shape row at (theta_i, |phi|): linear in theta_i and in |phi| between the bins' centres (shape_lookup)
    template <typename Float> Float shape(Row r, Float theta_i, Float phi) const {
        int i, j;
        Float ft, fp;
        dense_cell(theta_i, i, ft);
        Float t = clamp(std::abs(wrap_pi(phi)) * Float(shape_bins / Pi) - Float(0.5), Float(0), Float(shape_bins - 1.0));
        j = cell_index(t, shape_bins - 2);
        fp = t - Float(j);
        const double* base = &shapes[(size_t(r) * dense_nodes + i) * shape_bins + j];
        Float a0 = Float(base[0]), a1 = Float(base[1]), b0 = Float(base[shape_bins]), b1 = Float(base[shape_bins + 1]);
        Float a = a0 + fp * (a1 - a0), b = b0 + fp * (b1 - b0);
        return a + ft * (b - a);
    }

  private:
    static bool read_u32(FILE* f, uint32_t& v) { return std::fread(&v, 4, 1, f) == 1; }
};

}  // namespace fiberlab
