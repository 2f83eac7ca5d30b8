// fiberlab's nonsep model as a pbrt-v4 BxDF (docs/cpp.md "pbrt-v4").
//
// pbrt-v4's hair frame (HairBxDF, src/pbrt/bxdfs.cpp): x along the fiber (dp/du), sin theta = w.x,
// phi = atan2(w.z, w.y), the shading normal z: fiberlab's fiber frame itself (docs/chiang2016.md
// "Conventions"), so directions pass through unchanged.
//
// Which direction is which (docs/theory.md §0, §3.1): pbrt samples wi given wo (the path arrives
// along wo from the camera), and fiberlab's sampler draws omega_o given omega_i. As pbrt's own
// HairBxDF, the BxDF takes fiberlab's omega_i = wo and omega_o = wi:
//   f(wo, wi)   = S(omega_i = wo, omega_o = wi) / |cos theta_wi|   (pbrt multiplies by |cos| again)
//   PDF(wo, wi) = fiberlab pdf(omega_i = wo, omega_o = wi)           (solid angle)
// The models are far-field BCSDFs: the offset h is integrated, so pbrt's per-hit h is not used.
//
// The model is built once per material (its tables), outside the BxDF, and shared by every hit:
// a fiberlab::NonSep<float> is thread-safe after construction. Its RGB result is turned into the
// sampled wavelengths with pbrt's RGBUnboundedSpectrum (the stub's RGBToSampled).
#pragma once

#include <cstdint>
#include <cstring>
#include <string>

#include "fiberlab/fiberlab.hpp"

namespace pbrt {

class FiberlabBxDF {
  public:
    using Model = fiberlab::NonSep<Float>;

    FiberlabBxDF(const Model* model, const SampledWavelengths& lambda) : model(model), lambda(lambda) {}

    PBRT_CPU_GPU SampledSpectrum f(Vector3f wo, Vector3f wi, TransportMode mode) const {
        (void)mode;
        Float cos_i = AbsCosTheta(wi);
        if (cos_i == 0) return SampledSpectrum(0.f);
        fiberlab::RGB<Float> S = model->eval(ToFiber(wo), ToFiber(wi));
        return Spectrum(S, 1 / cos_i);
    }

    PBRT_CPU_GPU pstd::optional<BSDFSample> Sample_f(Vector3f wo, Float uc, Point2f u, TransportMode mode,
                                                    BxDFReflTransFlags sampleFlags = BxDFReflTransFlags::All) const {
        if (sampleFlags != BxDFReflTransFlags::All) return {};
        // fiberlab's sampler takes 6 uniforms: each of pbrt's 3 is split into two 16-bit ones
        Float v[6];
        Demux(uc, v[0], v[3]);
        Demux(u[0], v[1], v[2]);
        Demux(u[1], v[4], v[5]);
        fiberlab::Sample<Float> s = model->sample(ToFiber(wo), v);
        if (!(s.pdf > 0)) return {};
        Vector3f wi = FromFiber(s.wo);
        Float cos_i = AbsCosTheta(wi);
        if (cos_i == 0) return {};
        // f at the sampled direction, as pbrt-v4's HairBxDF::Sample_f returns it (weight * pdf is the
        // same S up to the rounding of phi)
        return BSDFSample(f(wo, wi, mode), wi, s.pdf, Flags());
    }

    PBRT_CPU_GPU Float PDF(Vector3f wo, Vector3f wi, TransportMode mode,
                          BxDFReflTransFlags sampleFlags = BxDFReflTransFlags::All) const {
        (void)mode;
        if (sampleFlags != BxDFReflTransFlags::All) return 0;
        return model->pdf(ToFiber(wo), ToFiber(wi));
    }

    PBRT_CPU_GPU BxDFFlags Flags() const { return BxDFFlags::GlossyReflection | BxDFFlags::GlossyTransmission; }
    PBRT_CPU_GPU void Regularize() {}
    PBRT_CPU_GPU static constexpr const char* Name() { return "FiberlabBxDF"; }
    std::string ToString() const { return "[ FiberlabBxDF nonsep ]"; }

    /// pbrt's hair frame is fiberlab's: (x, y, z) unchanged
    static fiberlab::Vec3<Float> ToFiber(Vector3f w) { return {w.x, w.y, w.z}; }
    static Vector3f FromFiber(const fiberlab::Vec3<Float>& w) { return Vector3f(w.x, w.y, w.z); }

  private:
    SampledSpectrum Spectrum(const fiberlab::RGB<Float>& rgb, Float scale) const {
        return RGBToSampled(rgb[0] * scale, rgb[1] * scale, rgb[2] * scale, lambda);
    }
    /// two uniforms of 16 bits from the even and odd bits of one (pbrt-v3's DemuxFloat)
    static void Demux(Float f, Float& a, Float& b) {
        uint64_t v = uint64_t(double(f) * double(1ull << 32));
        auto compact = [](uint64_t x) {
            x &= 0x5555555555555555ull;
            x = (x | (x >> 1)) & 0x3333333333333333ull;
            x = (x | (x >> 2)) & 0x0f0f0f0f0f0f0f0full;
            x = (x | (x >> 4)) & 0x00ff00ff00ff00ffull;
            x = (x | (x >> 8)) & 0x0000ffff0000ffffull;
            return uint32_t(x);
        };
        a = Float(compact(v)) / Float(1 << 16);
        b = Float(compact(v >> 1)) / Float(1 << 16);
    }

    const Model* model;
    SampledWavelengths lambda;
};

}  // namespace pbrt
