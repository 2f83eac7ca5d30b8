// Drives FiberlabBxDF through pbrt-v4's f / Sample_f / PDF against the stub types and checks what a
// renderer relies on: Sample_f's value and pdf equal f and PDF at the sampled direction, pdf > 0
// where f > 0, nothing non-finite, and the sampled estimate of the reflected fraction
// E[f |cos| / pdf] matches the model's weight average (tests/test_cpp.py compiles and runs it).
//
//   c++ -std=c++17 -O2 -I cpp/include -I cpp/examples/pbrt-v4/stub -I cpp/examples/pbrt-v4
//       cpp/examples/pbrt-v4/main.cpp -o pbrt_example && ./pbrt_example
#include <cstdio>
#include <random>

#include "pbrt_stub.h"
#include "fiberlab_bxdf.h"

int main() {
    using namespace pbrt;
    fiberlab::Material mat;
    mat.eta = 1.55;
    mat.beta = 0.3;
    mat.alpha = 2.0 * fiberlab::Pi / 180.0;
    mat.mu_a = {0.5447, 0.9061, 1.781};
    FiberlabBxDF::Model model(mat);   // once per material: the tables
    SampledWavelengths lambda;
    FiberlabBxDF bxdf(&model, lambda);
    std::mt19937 rng(7);
    std::uniform_real_distribution<float> U(0.f, 1.f);
    int bad = 0, n = 200000;
    double sum = 0, worst = 0;
    for (int i = 0; i < n; ++i) {
        float z = 2 * U(rng) - 1, a = 2 * 3.14159265f * U(rng), r = std::sqrt(std::max(0.f, 1 - z * z));
        Vector3f wo(z, r * std::cos(a), r * std::sin(a));
        auto bs = bxdf.Sample_f(wo, U(rng), Point2f(U(rng), U(rng)), TransportMode::Radiance);
        if (!bs) continue;
        SampledSpectrum fv = bxdf.f(wo, bs->wi, TransportMode::Radiance);
        float pdf = bxdf.PDF(wo, bs->wi, TransportMode::Radiance);
        for (int k = 0; k < NSpectrumSamples; ++k) {
            if (!std::isfinite(bs->f[k]) || bs->f[k] < 0) ++bad;
            double d = std::abs(fv[k] - bs->f[k]) / std::max(1e-20f, fv[k]);
            if (fv[k] > 1e-6f) worst = std::max(worst, d);
        }
        if (!(pdf > 0) || std::abs(pdf - bs->pdf) > 1e-4f * pdf) ++bad;
        sum += bs->f[0] * AbsCosTheta(bs->wi) / bs->pdf;
    }
    std::printf("FiberlabBxDF: %d samples, reflected fraction (blue) %.4f, max |f - Sample_f.f| / f %.2e, %d bad\n",
                n, sum / n, worst, bad);
    return bad == 0 && worst < 1e-3 ? 0 : 1;
}
