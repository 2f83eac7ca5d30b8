// fiberlab C++: the fiber frame, special functions and the shared lobe pieces.
//
// Header-only, C++17, standard library only. Every formula here is the one the Python package
// evaluates (src/fiberlab/special.py, frame.py, optics.py, lobes/longitudinal.py,
// lobes/azimuthal.py, lobes/logistic.py); docs/theory.md sections are cited as §x.y.
//
// Fiber frame (docs/theory.md §0): axis +x, both directions point away from the fiber,
//   sin theta = w.x,  phi = atan2(w.z, w.y),  w(theta, phi) = (sin t, cos t cos p, cos t sin p).
// phi = phi_o - phi_i is the relative azimuth. docs/cpp.md gives the maps to pbrt-v4's and
// Mitsuba 3's hair frames.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace fiberlab {

/// Bad parameters are reported by this exception (the C ABI turns it into a status code).
struct Error : std::invalid_argument {
    using std::invalid_argument::invalid_argument;
};

constexpr double Pi = 3.14159265358979323846;
constexpr double TwoPi = 2.0 * Pi;
constexpr double InvTwoPi = 1.0 / TwoPi;
/// floor of a divisor that can reach 0 (special.TINY_DENOMINATOR)
constexpr double TinyDenominator = 1e-30;
/// floor of a float32 quantity whose log is taken (special.TINY_FLOAT32)
constexpr double TinyFloat32 = 1e-38;
/// floor of the uniform of sampleM's radial step (lobes.longitudinal.U_FLOOR = 2^-25)
constexpr double UFloor = 1.0 / 33554432.0;
/// the largest float32 below 1: a rescaled uniform stays in [0, 1)
constexpr double OneMinusEps = 1.0 - 1.0 / 16777216.0;

template <typename Float> struct Vec3 {
    Float x = 0, y = 0, z = 0;
};

/// One value per colour channel (fiberlab's mu_a channels; always RGB here).
template <typename Float> using RGB = std::array<Float, 3>;

/// What sample() returns: the exit direction, S / pdf per channel, and the pdf.
template <typename Float> struct Sample {
    Vec3<Float> wo;
    RGB<Float> weight{};
    Float pdf = 0;
};

// --- the fiber frame (src/fiberlab/frame.py) --------------------------------------------------

template <typename Float> inline Vec3<Float> direction(Float theta, Float phi) {
    Float st = std::sin(theta), ct = std::cos(theta);
    return {st, ct * std::cos(phi), ct * std::sin(phi)};
}

/// (theta, phi) of a direction: theta = atan2(x, sqrt(y^2 + z^2)), phi = atan2(z, y).
template <typename Float> inline void angles(const Vec3<Float>& w, Float& theta, Float& phi) {
    theta = std::atan2(w.x, std::sqrt(w.y * w.y + w.z * w.z));
    phi = std::atan2(w.z, w.y);
}

/// phi wrapped to [-pi, pi).
template <typename Float> inline Float wrap_pi(Float phi) {
    return phi - Float(TwoPi) * std::floor((phi + Float(Pi)) * Float(InvTwoPi));
}

template <typename Float> inline Float clamp(Float x, Float lo, Float hi) { return std::min(std::max(x, lo), hi); }

/// floor(t) clamped to [0, hi] as an index (NaN gives 0: a table read never leaves its array)
template <typename Float> inline int cell_index(Float t, int hi) {
    Float j = std::floor(t);
    return j >= Float(0) ? (j <= Float(hi) ? int(j) : hi) : 0;
}

template <typename Float> inline bool finite(const Vec3<Float>& w) {
    return std::isfinite(w.x) && std::isfinite(w.y) && std::isfinite(w.z);
}

/// Bravais' index eta' = sqrt(eta^2 - sin^2 theta) / cos theta (§0), cos theta floored at 1e-12.
template <typename Float> inline Float eta_perp(Float eta, Float theta) {
    Float s = std::sin(theta), c = std::max(std::cos(theta), Float(1e-12));
    return std::sqrt(std::max(eta * eta - s * s, Float(0))) / c;
}

// --- special functions (src/fiberlab/special.py) ----------------------------------------------

/// ln(1 - e^-y), y > 0, without cancellation (Maechler's switch at ln 2).
template <typename Float> inline Float log1mexp(Float y) {
    y = std::max(y, Float(1e-30));
    if (y < Float(0.6931471805599453)) return std::log(std::max(-std::expm1(-y), Float(1e-30)));
    return std::log1p(-std::exp(-y));
}

/// Coefficients of ln i0e (special.py): b_k = 64^k / (k!)^2 of the power series in s = (x/16)^2
/// (A&S 9.6.10) and a_k = ((2k-1)!!)^2 / (k! 8^k) of the Hankel expansion (A&S 9.7.1), 31 each.
struct I0Coefficients {
    double series[31], hankel[31];
    constexpr I0Coefficients() : series(), hankel() {
        series[0] = hankel[0] = 1.0;
        for (int k = 1; k < 31; ++k) {
            series[k] = series[k - 1] * 64.0 / (double(k) * k);
            hankel[k] = hankel[k - 1] * double(2 * k - 1) * (2 * k - 1) / (8.0 * k);
        }
    }
};
inline constexpr I0Coefficients I0Coeffs{};

/// ln(e^-|x| I0(x)) (§1.2): power series below 16, Hankel expansion above; ~1e-14 in double.
template <typename Float> inline Float log_i0e(Float x) {
    double ax = std::abs(double(x)), acc = 0.0;
    if (ax < 16.0) {
        double s = ax * ax / 256.0;
        for (int k = 30; k >= 1; --k) acc = acc * s + I0Coeffs.series[k];
        return Float(std::log1p(s * acc) - ax);
    }
    double y = 1.0 / ax;
    for (int k = 30; k >= 0; --k) acc = acc * y + I0Coeffs.hankel[k];
    return Float(-0.5 * (std::log(TwoPi) + std::log(ax)) + std::log(acc));
}

/// Density on the circle of a Gaussian of variance v wrapped over 2 pi (§1.5): images k = -2..2
/// (k = -1..1 for v < 1) below v = pi, the 6-term Fourier series above.
template <typename Float> inline Float wrapped_gaussian(Float phi, double v) {
    Float x = wrap_pi(phi);
    v = std::max(v, TinyDenominator);
    if (v >= Pi) {
        Float acc = 1;
        for (int n = 1; n <= 6; ++n) acc += Float(2.0 * std::exp(-0.5 * n * n * v)) * std::cos(Float(n) * x);
        return std::max(acc * Float(InvTwoPi), Float(0));
    }
    int k_max = v < 1.0 ? 1 : 2;
    Float inv2v = Float(0.5 / v), acc = std::exp(-x * x * inv2v);
    for (int k = 1; k <= k_max; ++k) {
        Float a = x - Float(TwoPi * k), b = x + Float(TwoPi * k);
        acc += std::exp(-a * a * inv2v) + std::exp(-b * b * inv2v);
    }
    return acc / Float(std::sqrt(TwoPi * v));
}

/// Gauss-Legendre nodes and weights on [-1, 1] (Newton on the Legendre recurrence).
inline void gauss_legendre(int n, std::vector<double>& x, std::vector<double>& w) {
    if (n < 1) throw Error("gauss_legendre needs n >= 1");
    x.assign(n, 0.0);
    w.assign(n, 0.0);
    for (int i = 0; i < (n + 1) / 2; ++i) {
        double z = std::cos(Pi * (i + 0.75) / (n + 0.5)), dp = 1.0;
        for (int it = 0; it < 100; ++it) {
            double p0 = 1.0, p1 = 0.0;
            for (int j = 1; j <= n; ++j) { double p2 = p1; p1 = p0; p0 = ((2.0 * j - 1.0) * z * p1 - (j - 1.0) * p2) / j; }
            dp = n * (z * p0 - p1) / (z * z - 1.0);
            double dz = p0 / dp;
            z -= dz;
            if (std::abs(dz) < 1e-16) break;
        }
        double p0 = 1.0, p1 = 0.0;   // the derivative at the converged node
        for (int j = 1; j <= n; ++j) { double p2 = p1; p1 = p0; p0 = ((2.0 * j - 1.0) * z * p1 - (j - 1.0) * p2) / j; }
        dp = n * (z * p0 - p1) / (z * z - 1.0);
        x[i] = -z;
        x[n - 1 - i] = z;
        w[i] = w[n - 1 - i] = 2.0 / ((1.0 - z * z) * dp * dp);
    }
    if (n % 2 == 1) x[n / 2] = 0.0;
}

// --- Fresnel and attenuation (optics.py, lobes/azimuthal.py; §1.6) --------------------------

/// Exact unpolarised Fresnel reflectance of a smooth dielectric (Walter et al. 2007 eq. 22);
/// total internal reflection gives 1.
template <typename Float> inline Float fresnel_dielectric(Float cos_i, Float eta) {
    Float c = clamp(cos_i, Float(0), Float(1));
    Float g2 = eta * eta - 1 + c * c;
    if (g2 <= 0) return 1;
    Float g = std::sqrt(g2), gpc = g + c, gmc = g - c;
    Float a = gmc / std::max(gpc, Float(TinyDenominator));
    Float b = (c * gpc - 1) / (c * gmc + 1);
    return std::min(Float(0.5) * a * a * (1 + b * b), Float(1));
}

/// What the attenuation of every order needs of the longitudinal angle theta that drives it
/// (theta_d for d'Eon 2011 and nonsep, theta_i for Chiang 2016): eta', cos theta, 1 / cos theta_t.
template <typename Float> struct Incidence {
    Float eta_p, cos_t, inv_cos_tt;
    Incidence(Float eta, Float theta) {
        Float stt = std::sin(theta) / eta;
        eta_p = eta_perp(eta, theta);
        cos_t = std::cos(theta);
        inv_cos_tt = 1 / std::sqrt(std::max(1 - stt * stt, Float(1e-12)));
    }
};

/// The smooth fiber at offset h (§1.5, §1.6): Fresnel factor F = F(eta, cos theta cos gamma_i),
/// chord transmittance T = exp(-mu_a 2 cos gamma_t / cos theta_t) per channel, and the angles of
/// Phi(p, h) = 2 p gamma_t - 2 gamma_i + p pi (paper eq. 3).
template <typename Float> struct SmoothFiber {
    Float F, gamma_i, gamma_t;
    RGB<Float> T;
    SmoothFiber(const Incidence<Float>& in, Float h, Float eta, const RGB<Float>& mu_a) {
        h = clamp(h, Float(-1), Float(1));
        Float cos_gi = std::sqrt(std::max(1 - h * h, Float(0)));
        F = fresnel_dielectric(in.cos_t * cos_gi, eta);
        Float sgt = clamp(h / in.eta_p, Float(-1), Float(1));
        gamma_i = std::asin(h);
        gamma_t = std::asin(sgt);
        Float chord = 2 * std::sqrt(std::max(1 - sgt * sgt, Float(0))) * in.inv_cos_tt;
        for (int c = 0; c < 3; ++c) T[c] = std::exp(-mu_a[c] * chord);
    }
    Float shift(int p) const { return Float(2 * p) * gamma_t - 2 * gamma_i + Float(p * Pi); }
    /// A(0) = F, A(p) = (1 - F)^2 F^(p-1) T^p
    Float A(int p, int c) const {
        if (p == 0) return F;
        Float a = (1 - F) * (1 - F) * T[c];
        for (int k = 1; k < p; ++k) a *= F * T[c];
        return a;
    }
    /// sum_{p >= p_min} A(p) = (1 - F) F^(p_min-1) T^p_min * [(1 - F) / (1 - F T)], the bracket in [0, 1]
    Float residual(int p_min, int c) const {
        Float om = 1 - F, denom = 1 - F * T[c];
        Float ratio = denom > 0 ? std::min(om / std::max(denom, Float(TinyDenominator)), Float(1)) : Float(1);
        Float head = om * T[c];
        for (int k = 1; k < p_min; ++k) head *= F * T[c];
        return head * ratio;
    }
};

/// Smooth R azimuth N_R(phi) = 1/4 |cos(phi/2)| F(eta, cos theta_d |cos(phi/2)|) (§1.5).
template <typename Float> inline Float smooth_reflection_azimuth(Float phi, Float theta_d, Float eta) {
    Float c = std::abs(std::cos(Float(0.5) * phi));
    return Float(0.25) * c * fresnel_dielectric(std::cos(theta_d) * c, eta);
}

// --- the longitudinal function and its sampler (lobes/longitudinal.py; §1.2, §2.1) -----------

/// A cone beyond the pole is its reflection about the pole (same cone, |cos| kept).
template <typename Float> inline Float fold_cone(Float tc) {
    return std::abs(tc) > Float(0.5 * Pi) ? std::copysign(Float(Pi), tc) - tc : tc;
}

/// M(v, theta_cone, theta_o) (paper eq. 5, §1.2 "exact log form"):
///   ln M = -2 sin^2((theta_o - theta_cone)/2) / v - ln v - ln(1 - e^{-2/v}) + ln i0e(cos theta_cone cos theta_o / v)
/// so that int M cos theta_o d theta_o = 1 without cancellation for any v > 0.
template <typename Float> inline Float longitudinal(double v, Float theta_cone, Float theta_o) {
    v = std::max(v, 1e-30);
    Float inv_v = Float(1.0 / v), tc = fold_cone(theta_cone);
    Float a = std::max(std::cos(tc) * std::cos(theta_o), Float(0)) * inv_v;
    Float s = std::sin(Float(0.5) * (theta_o - tc));
    Float log_norm = Float(std::log(v) + log1mexp(2.0 / v));
    return std::exp(-2 * s * s * inv_v - log_norm + log_i0e(a));
}

/// M of a lobe of constant width: ln v + ln(1 - e^{-2/v}) and 1/v computed once (the same numbers
/// as longitudinal(v, cone, theta_o)); ``cos_o`` = cos theta_o, shared by every order.
struct LongitudinalWidth {
    double v = 1, inv_v = 1, log_norm = 0;
    LongitudinalWidth() = default;
    explicit LongitudinalWidth(double v_) : v(std::max(v_, 1e-30)), inv_v(1.0 / v), log_norm(std::log(v) + log1mexp(2.0 / v)) {}
    template <typename Float> Float operator()(Float theta_cone, Float theta_o, Float cos_o) const {
        Float tc = fold_cone(theta_cone);
        Float a = std::max(std::cos(tc) * cos_o, Float(0)) * Float(inv_v);
        Float s = std::sin(Float(0.5) * (theta_o - tc));
        return std::exp(-2 * s * s * Float(inv_v) - Float(log_norm) + log_i0e(a));
    }
};

/// Sample theta_o with density M cos theta_o (d'Eon et al. 2013, §2.1): u = 1 + v ln(u1 + (1 - u1)
/// e^{-2/v}) as a log-sum-exp, then a rotation about the cone by 2 pi u2.
template <typename Float> inline Float sample_longitudinal(Float u1, Float u2, double v, Float theta_cone) {
    v = std::max(v, 1e-30);
    Float la = std::log(std::max(u1, Float(UFloor))), l1 = std::log(std::max(1 - u1, Float(TinyFloat32)));
    Float lb = l1 - Float(2.0 / v), hi = std::max(la, lb), lo = std::min(la, lb);
    Float log_sum = hi + std::log(1 + std::exp(lo - hi));
    Float omu = clamp(Float(-v) * log_sum, Float(0), Float(2));
    Float u = 1 - omu, sin_perp = std::sqrt(std::max(omu * (2 - omu), Float(0)));
    Float tc = fold_cone(theta_cone);
    Float sin_o = u * std::sin(tc) + sin_perp * std::cos(Float(TwoPi) * u2) * std::cos(tc);
    return std::asin(clamp(sin_o, Float(-1), Float(1)));
}

// --- the trimmed logistic (lobes/logistic.py; §3.3) ------------------------------------------

template <typename Float> inline Float logistic(Float x, Float s) {
    Float e = std::exp(-std::abs(x) / s);
    return e / (s * (1 + e) * (1 + e));
}

inline double logistic_cdf(double x, double s) { return 1.0 / (1.0 + std::exp(std::min(-x / s, 700.0))); }

/// l(x, s) / (L(pi) - L(-pi)) on [-pi, pi], 0 outside; x is wrapped by the caller.
template <typename Float> inline Float trimmed_logistic(Float x, Float s, Float norm) {
    return (x >= Float(-Pi) && x <= Float(Pi)) ? logistic(x, s) / norm : Float(0);
}

template <typename Float> inline Float sample_trimmed_logistic(Float u, double s) {
    double la = logistic_cdf(-Pi, s), lb = logistic_cdf(Pi, s);
    Float up = Float(la) + u * Float(lb - la);
    return clamp(Float(-s) * std::log(1 / up - 1), Float(-Pi), Float(Pi));
}

inline void check_finite(const char* name, double v) {
    if (!std::isfinite(v)) throw Error(std::string(name) + " must be finite");
}

/// The material every model is built from: relative index eta, Beckmann roughness beta, scale
/// tilt alpha (radians, shading normal toward +x), absorption per unit radius (RGB).
struct Material {
    double eta = 1.55, beta = 0.3, alpha = 0.0;
    std::array<double, 3> mu_a{0.0, 0.0, 0.0};
    /// The Python Fiber's checks (src/fiberlab/fiber.py).
    void check() const {
        check_finite("eta", eta); check_finite("beta", beta); check_finite("alpha", alpha);
        if (eta <= 0) throw Error("eta must be > 0");
        if (beta < 0 || beta > 10) throw Error("beta must be in [0, 10]");
        if (std::abs(alpha) >= Pi / 4) throw Error("alpha (radians) must satisfy |alpha| < pi/4");
        for (double m : mu_a) {
            check_finite("mu_a", m);
            if (m < 0) throw Error("mu_a must be >= 0");
        }
    }
};

}  // namespace fiberlab
