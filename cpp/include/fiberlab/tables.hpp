// Tabulated azimuthal functions N_p(phi; theta_d), built once per material in C++
// (src/fiberlab/lobes/azimuthal_table.py; docs/theory.md §1.5).
//
//   N_p(phi; theta_d) = 1/2 sum_k w_k A(p, h_k; theta_d) D(phi - Phi(p, h_k; eta'(theta_d)); v_N,p)
//
// on the Python table's grid and with its interpolation, so that the C++ models read the numbers
// the Python models read: x = |wrap(phi)| in [0, pi] (linear), rows in s with cos theta_d =
// (s + s^2)/2 (linear, or Catmull-Rom with one ghost row at each end by quadratic extrapolation),
// the resolution rule grid_size(). A table may carry other node weights than A (the sampler's
// Q_p, whose "channels" are the proxy levels), and the closed-form tail's energy
// 1/2 sum_k w_k sum_{p > P} A(p, h_k) on N_TAIL rows in cos theta_d.
#pragma once

#include <functional>
#include <map>

#include "core.hpp"

namespace fiberlab {

struct TableRule {
    static constexpr double KPhi = 0.1, KCos = 6.5, KCosTT = 3.5;
    static constexpr int PSat = 5, NCosTT = 48, LinearRows = 3, NMin = 33, NPhiMax = 8193, NCosMax = 1025;
    static constexpr long LinearMaxCells = 60000, MaxCells = 4000000;
    static constexpr int NTail = 2049;
    /// (n_phi, n_cos) of the cubic-in-theta_d table of order p (azimuthal_table.grid_size)
    static std::pair<int, int> grid_size(int p, double v_n) {
        double sigma = std::sqrt(std::max(v_n, TinyDenominator));
        int n_phi = std::max(int(std::ceil(Pi / (KPhi * sigma))) + 1, NMin);
        int n_cos = p == 1 ? std::max(NCosTT, int(std::ceil(KCosTT / sigma)))
                           : std::max(int(std::ceil(KCos * (std::min(p, PSat) - 1) / sigma)), NMin);
        return {n_phi, n_cos};
    }
};

/// Values of the mixture at one (row, node): per channel, the weight of node k for order p.
using NodeWeights = std::function<void(int p, int k, const SmoothFiber<double>& sf, double* out)>;

class AzimuthalTable {
  public:
    struct Grid { int n_phi = 0, n_cos = 0; size_t offset = 0; };

    /// terms: (p, v_N) ascending; n_ch channels; weights(p, k, smooth fiber at (theta_d, h_k), out[n_ch]).
    AzimuthalTable(double eta, const std::vector<std::pair<int, double>>& terms, int n_ch, int n_nodes,
                   const NodeWeights& weights, const RGB<double>& mu = {0, 0, 0})
        : n_ch_(n_ch), mu_(mu) {
        gauss_legendre(n_nodes, x_, w_);
        rule(terms);
        std::vector<double> vals;
        for (auto& [p, v] : terms) {
            auto it = grids_.find(p);
            if (it == grids_.end()) continue;
            Grid& g = it->second;
            g.offset = data_.size();
            build_order(eta, p, v, g, weights, vals);
            data_.insert(data_.end(), vals.begin(), vals.end());
        }
        for (auto& [p, g] : grids_) {
            if (p >= int(by_order_.size())) by_order_.resize(p + 1);
            by_order_[p] = g;
        }
    }

    bool has(int p) const { return p >= 0 && p < int(by_order_.size()) && by_order_[p].n_phi > 0; }
    bool cubic() const { return cubic_; }
    const std::map<int, Grid>& grids() const { return grids_; }
    size_t cells() const { return data_.size(); }

    /// The interpolant of order p at (phi, cos theta_d) for channel c, clamped at 0 (orders_at).
    template <typename Float> Float lookup(int p, Float phi, Float cos_d, int c) const {
        Float out;
        lookup(p, phi_coordinate(phi), row_coordinate(cos_d), c, 1, &out);
        return out;
    }

    /// x = |wrap(phi)|, the table's phi axis
    template <typename Float> static Float phi_coordinate(Float phi) { return std::abs(wrap_pi(phi)); }
    /// s with cos theta_d = (s + s^2) / 2, the table's row axis
    template <typename Float> static Float row_coordinate(Float cos_d) {
        return std::sqrt(Float(0.25) + 2 * clamp(cos_d, Float(0), Float(1))) - Float(0.5);
    }

    /// Channels c0 .. c0 + nc - 1 of order p at (x, s) (phi_coordinate, row_coordinate): linear in
    /// phi, Catmull-Rom over the stored rows k .. k+3 (ghost row 0) or linear over k+1, k+2.
    template <typename Float> void lookup(int p, Float x, Float s, int c0, int nc, Float* out) const {
        const Grid& g = by_order_[p];
        int j, k;
        Float fu, f;
        cell(x * Float((g.n_phi - 1) / Pi), g.n_phi, j, fu);
        cell(s * Float(g.n_cos - 1.0), g.n_cos, k, f);
        Float w[4];
        int rows;
        if (cubic_) {
            Float t2 = f * f, t3 = t2 * f;
            w[0] = Float(0.5) * (-t3 + 2 * t2 - f);
            w[1] = Float(0.5) * (3 * t3 - 5 * t2 + 2);
            w[2] = Float(0.5) * (-3 * t3 + 4 * t2 + f);
            w[3] = Float(0.5) * (t3 - t2);
            rows = 4;
        } else {
            w[0] = 1 - f;
            w[1] = f;
            rows = 2;
            k += 1;
        }
        size_t row = size_t(g.n_phi) * n_ch_;
        const double* base = &data_[g.offset + size_t(k) * row + size_t(j) * n_ch_ + c0];
        for (int c = 0; c < nc; ++c) {
            Float acc = 0;
            for (int m = 0; m < rows; ++m) {
                Float a = Float(base[m * row + c]), b = Float(base[m * row + n_ch_ + c]);
                acc += w[m] * (a + fu * (b - a));
            }
            out[c] = std::max(acc, Float(0));
        }
    }

    /// j = clip(floor(t), 0, n - 2), f = t - j (lobes.tables.cell)
    template <typename Float> static void cell(Float t, int n, int& j, Float& f) {
        j = cell_index(t, n - 2);
        f = t - Float(j);
    }

  private:
    /// Full-resolution grids of the orders p = 1, 2, ... that fit (AzimuthalTable._rule_grids).
    void rule(const std::vector<std::pair<int, double>>& terms) {
        double v1 = 0.25, v_sat = -1;
        for (auto& [p, v] : terms) {
            if (p == 1) v1 = v;
            if (p >= 2 && v_sat < 0) v_sat = v;
        }
        if (v_sat < 0) v_sat = 4.0 * v1;
        auto sat = TableRule::grid_size(TableRule::PSat, v_sat);
        cubic_ = !(long(sat.first) * (TableRule::LinearRows * sat.second + 2) <= TableRule::LinearMaxCells);
        int n_cos_max = cubic_ ? TableRule::NCosMax : 3 * TableRule::NCosMax;
        long cells = 0;
        for (auto& [p, v] : terms) {
            auto gs = TableRule::grid_size(p, v);
            int n_phi = gs.first, n_cos = cubic_ ? gs.second : TableRule::LinearRows * gs.second;
            if (n_phi > TableRule::NPhiMax || n_cos > n_cos_max || cells + long(n_phi) * (n_cos + 2) > TableRule::MaxCells)
                break;   // this order and all above: quadrature
            cells += long(n_phi) * (n_cos + 2);
            grids_[p] = Grid{n_phi, n_cos, 0};
        }
    }

    /// One order's block (n_cos + 2 rows incl. ghosts, n_phi columns, channels interleaved).
    void build_order(double eta, int p, double v, const Grid& g, const NodeWeights& weights, std::vector<double>& out) const {
        switch (n_ch_) {
            case 3: build_order_n<3>(eta, p, v, g, weights, out); break;
            case 8: build_order_n<8>(eta, p, v, g, weights, out); break;
            case 11: build_order_n<11>(eta, p, v, g, weights, out); break;
            default: build_order_n<0>(eta, p, v, g, weights, out); break;
        }
    }

    /// The sum over the nodes adds each node's Gaussian images exp(-y^2 / 2v) / sqrt(2 pi v) along the
    /// row, over the points where an image exceeds e^-46 of its peak. The image values come from
    /// four interleaved recurrences g_{j+4} = g_j r_j, r_{j+4} = r_j e^{-16 dx^2 / v} (products
    /// instead of an exp per point; independent chains the compiler vectorises). NC: channels
    /// (0: n_ch_ at run time).
    template <int NC>
    void build_order_n(double eta, int p, double v, const Grid& g, const NodeWeights& weights, std::vector<double>& out) const {
        const int n_phi = g.n_phi, n_cos = g.n_cos, nc = NC ? NC : n_ch_;
        out.assign(size_t(n_cos + 2) * n_phi * nc, 0.0);
        const double dx = Pi / (n_phi - 1), norm = 1.0 / std::sqrt(TwoPi * v);
        const double L = std::sqrt(92.0 * v), q4 = std::exp(-16.0 * dx * dx / v);
        const double c1 = std::exp(-0.5 * dx * dx / v), c2 = std::exp(-dx * dx / v);
        std::vector<double> wt(nc), scratch(size_t(n_phi) + 8);
        for (int r = 0; r < n_cos; ++r) {
            double s = double(r) / (n_cos - 1), c = 0.5 * s * (1.0 + s);
            Incidence<double> in(eta, std::acos(c));
            double* row = &out[size_t(r + 1) * n_phi * nc];
            for (size_t k = 0; k < x_.size(); ++k) {
                SmoothFiber<double> sf(in, x_[k], eta, mu_);
                weights(p, int(k), sf, wt.data());
                double shift = sf.shift(p), hw = 0.5 * w_[k];
                for (int ch = 0; ch < nc; ++ch) wt[ch] *= hw;
                if (v >= Pi) {   // broad: the Fourier series, point by point
                    for (int j = 0; j < n_phi; ++j) {
                        double d = wrapped_gaussian(j * dx - shift, v);
                        for (int ch = 0; ch < nc; ++ch) row[j * nc + ch] += wt[ch] * d;
                    }
                    continue;
                }
                // images at shift + 2 pi m that reach [0, pi] within L, summed into scratch over the
                // union of their windows, then added to the row once
                int m_lo = int(std::ceil((-L - shift) / TwoPi)), m_hi = int(std::floor((Pi + L - shift) / TwoPi));
                int u_lo = n_phi, u_hi = -1;
                for (int m = m_lo; m <= m_hi; ++m) {
                    double cen = shift + TwoPi * m;
                    int j_lo = std::max(0, int(std::ceil((cen - L) / dx))), j_hi = std::min(n_phi - 1, int(std::floor((cen + L) / dx)));
                    if (j_lo > j_hi) continue;
                    if (u_hi < u_lo) {
                        std::fill(scratch.begin() + j_lo, scratch.begin() + j_hi + 1, 0.0);
                        u_lo = j_lo;
                        u_hi = j_hi;
                    } else {
                        if (j_lo < u_lo) { std::fill(scratch.begin() + j_lo, scratch.begin() + u_lo, 0.0); u_lo = j_lo; }
                        if (j_hi > u_hi) { std::fill(scratch.begin() + u_hi + 1, scratch.begin() + j_hi + 1, 0.0); u_hi = j_hi; }
                    }
                    // single steps g_{l+1} = g_l r_l, r_0 = e^{-y_0 dx / v} c1, r_{l+1} = r_l c2; a chain's
                    // ratio over four steps is the product of four single ones
                    double y0 = j_lo * dx - cen, r1[7], G[4], R[4];
                    r1[0] = std::exp(-y0 * dx / v) * c1;
                    for (int l = 1; l < 7; ++l) r1[l] = r1[l - 1] * c2;
                    G[0] = norm * std::exp(-y0 * y0 / (2 * v));
                    for (int l = 0; l < 4; ++l) {
                        if (l) G[l] = G[l - 1] * r1[l - 1];
                        R[l] = r1[l] * r1[l + 1] * r1[l + 2] * r1[l + 3];
                    }
                    double* sc = &scratch[j_lo];
                    int len = j_hi - j_lo + 1, full = len & ~3;
                    for (int j = 0; j < full; j += 4)
                        for (int l = 0; l < 4; ++l) {
                            sc[j + l] += G[l];
                            G[l] *= R[l];
                            R[l] *= q4;
                        }
                    for (int l = 0; full + l < len; ++l) sc[full + l] += G[l];
                }
                double* dst = row + size_t(u_lo > u_hi ? 0 : u_lo) * nc;
                for (int j = 0; j <= u_hi - u_lo; ++j) {
                    double gj = scratch[u_lo + j];
                    for (int ch = 0; ch < nc; ++ch) dst[j * nc + ch] += wt[ch] * gj;
                }
            }
        }
        // ghost rows (s = -ds and 1 + ds) by quadratic extrapolation, for Catmull-Rom
        size_t rs = size_t(n_phi) * nc;
        for (size_t i = 0; i < rs; ++i) {
            out[i] = 3 * out[rs + i] - 3 * out[2 * rs + i] + out[3 * rs + i];
            size_t last = size_t(n_cos) * rs;
            out[last + rs + i] = 3 * out[last + i] - 3 * out[last - rs + i] + out[last - 2 * rs + i];
        }
    }

    int n_ch_;
    RGB<double> mu_;
    bool cubic_ = false;
    std::vector<double> x_, w_;
    std::map<int, Grid> grids_;
    std::vector<Grid> by_order_;   ///< grids_ indexed by order (n_phi = 0: not tabulated)
    std::vector<double> data_;
};

/// Smallest P in [4, 64] whose remainder sum_{p > P} A is <= 1e-4 of the scattered power for
/// |theta_d| <= 1.4, every channel (lobe_sum.auto_max_order; d'Eon 2011 "rest" lobe).
inline int auto_max_order(double eta, const RGB<double>& mu, int n_nodes) {
    std::vector<double> x, w;
    gauss_legendre(n_nodes, x, w);
    const int NT = 36;
    // energy[p_min][theta][channel] computed on demand
    auto energy = [&](int p_min, int t, int c) {
        double td = 1.4 * t / (NT - 1), e = 0;
        Incidence<double> in(eta, td);
        for (int k = 0; k < n_nodes; ++k) e += w[k] * SmoothFiber<double>(in, x[k], eta, mu).residual(p_min, c);
        return 0.5 * e;
    };
    std::vector<double> total(NT * 3);
    const RGB<double> zero{0, 0, 0};
    for (int t = 0; t < NT; ++t) {
        double td = 1.4 * t / (NT - 1), omf = 0;
        Incidence<double> in(eta, td);
        for (int k = 0; k < n_nodes; ++k) omf += w[k] * SmoothFiber<double>(in, x[k], eta, zero).residual(1, 0);
        for (int c = 0; c < 3; ++c) total[t * 3 + c] = (1.0 - 0.5 * omf) + energy(1, t, c);
    }
    auto ok = [&](int P) {
        for (int t = 0; t < NT; ++t)
            for (int c = 0; c < 3; ++c)
                if (!(energy(P + 1, t, c) <= 1e-4 * total[t * 3 + c])) return false;
        return true;
    };
    int lo = 4, hi = 64;
    if (ok(lo)) return lo;
    if (!ok(hi)) return hi;
    while (hi - lo > 1) {
        int mid = (lo + hi) / 2;
        (ok(mid) ? hi : lo) = mid;
    }
    return hi;
}

}  // namespace fiberlab
