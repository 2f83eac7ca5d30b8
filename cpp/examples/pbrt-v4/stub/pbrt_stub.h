// A minimal stand-in for the pbrt-v4 types that cpp/examples/pbrt-v4/fiberlab_bxdf.h uses, so that
// the example compiles and runs without pbrt (tests/test_cpp.py). Names and signatures follow
// pbrt-v4 (src/pbrt/util/vecmath.h, spectrum.h, bxdfs.h, interaction.h); the bodies are the
// simplest that keep their meaning. In pbrt itself, include pbrt's headers instead of this file.
#pragma once

#include <cmath>
#include <cstdint>
#include <optional>
#include <string>

#define PBRT_CPU_GPU

namespace pbrt {

using Float = float;

struct Vector3f {
    Float x = 0, y = 0, z = 0;
    Vector3f() = default;
    Vector3f(Float x, Float y, Float z) : x(x), y(y), z(z) {}
};
struct Point2f {
    Float x = 0, y = 0;
    Point2f() = default;
    Point2f(Float x, Float y) : x(x), y(y) {}
    Float operator[](int i) const { return i == 0 ? x : y; }
};

inline Float AbsCosTheta(Vector3f w) { return std::abs(w.z); }   // the local frame's normal is z

namespace pstd {
template <typename T> using optional = std::optional<T>;
}

constexpr int NSpectrumSamples = 4;

/// pbrt's spectral samples of one path (only the wavelengths here)
struct SampledWavelengths {
    Float lambda[NSpectrumSamples] = {450, 500, 550, 650};
    Float operator[](int i) const { return lambda[i]; }
};

struct SampledSpectrum {
    Float v[NSpectrumSamples] = {};
    SampledSpectrum() = default;
    explicit SampledSpectrum(Float c) { for (auto& x : v) x = c; }
    Float operator[](int i) const { return v[i]; }
    Float& operator[](int i) { return v[i]; }
    explicit operator bool() const {
        for (Float x : v) if (x != 0) return true;
        return false;
    }
};

/// RGB to the sampled wavelengths. pbrt: RGBUnboundedSpectrum(*colorSpace, rgb).Sample(lambda), a
/// smooth spectrum through the colour space; here a step function, enough for the example.
inline SampledSpectrum RGBToSampled(Float r, Float g, Float b, const SampledWavelengths& lambda) {
    SampledSpectrum s;
    for (int i = 0; i < NSpectrumSamples; ++i) s[i] = lambda[i] < 490 ? b : lambda[i] < 580 ? g : r;
    return s;
}

enum class TransportMode { Radiance, Importance };

enum class BxDFReflTransFlags { Unset = 0, Reflection = 1 << 0, Transmission = 1 << 1, All = Reflection | Transmission };

enum BxDFFlags {
    Unset = 0, Reflection = 1 << 0, Transmission = 1 << 1, Diffuse = 1 << 2, Glossy = 1 << 3, Specular = 1 << 4,
    GlossyReflection = Glossy | Reflection, GlossyTransmission = Glossy | Transmission,
};
inline BxDFFlags operator|(BxDFFlags a, BxDFFlags b) { return BxDFFlags(int(a) | int(b)); }

struct BSDFSample {
    SampledSpectrum f;
    Vector3f wi;
    Float pdf = 0;
    BxDFFlags flags = Unset;
    Float eta = 1;
    bool pdfIsProportional = false;
    BSDFSample() = default;
    BSDFSample(SampledSpectrum f, Vector3f wi, Float pdf, BxDFFlags flags, Float eta = 1, bool pdfIsProportional = false)
        : f(f), wi(wi), pdf(pdf), flags(flags), eta(eta), pdfIsProportional(pdfIsProportional) {}
};

}  // namespace pbrt
