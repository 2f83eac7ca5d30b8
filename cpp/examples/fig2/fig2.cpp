// The paper's Fig. 2 setting as a lat-long image, from the header alone (docs/cpp.md "Examples").
//
//   c++ -std=c++17 -O2 -I cpp/include cpp/examples/fig2/fig2.cpp -o fig2
//   ./fig2 out.npy [alpha_deg=4] [n_phi=400] [n_theta=100] [model=nonsep]
//
// d'Eon, Marschner & Hanika 2014, Fig. 2: eta 1.55, beta 0.08, alpha +-4 deg, theta_i 0.5, mu_a 0.
// The grid is fiberlab's LatLong (src/fiberlab/grid.py): phi in [-pi, pi) in n_phi bins, theta_o in
// [-pi/2, pi/2] in n_theta bins; each bin holds the average of S over 3 x 3 points uniform in phi and
// in sin theta_o (FiberModel.image, supersample 3), the light arriving from (theta_i, phi_i = 0).
// Writes a float64 .npy of shape (5, n_theta, n_phi): the lobes R, TT, TRT, TRRT, rest.
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "fiberlab/fiberlab.hpp"

using namespace fiberlab;

static bool write_npy(const char* path, const std::vector<double>& data, int a, int b, int c) {
    FILE* f = std::fopen(path, "wb");
    if (!f) return false;
    char header[128];
    int n = std::snprintf(header, sizeof header, "{'descr': '<f8', 'fortran_order': False, 'shape': (%d, %d, %d), }", a, b, c);
    int total = 10 + n + 1, pad = (64 - total % 64) % 64;   // magic + version + length, header, '\n'
    std::string h(header);
    h.append(size_t(pad), ' ');
    h.push_back('\n');
    unsigned short len = static_cast<unsigned short>(h.size());
    std::fwrite("\x93NUMPY\x01\x00", 1, 8, f);
    std::fputc(len & 0xff, f);
    std::fputc(len >> 8, f);
    std::fwrite(h.data(), 1, h.size(), f);
    std::fwrite(data.data(), sizeof(double), data.size(), f);   // little-endian hosts
    return std::fclose(f) == 0;
}

int main(int argc, char** argv) {
    if (argc < 2) {
        std::fprintf(stderr, "usage: %s out.npy [alpha_deg=4] [n_phi=400] [n_theta=100] [model=nonsep]\n", argv[0]);
        return 2;
    }
    double alpha_deg = argc > 2 ? std::atof(argv[2]) : 4.0;
    int n_phi = argc > 3 ? std::atoi(argv[3]) : 400, n_theta = argc > 4 ? std::atoi(argv[4]) : 100;
    std::string model = argc > 5 ? argv[5] : "nonsep";
    const double theta_i = 0.5;
    const int k = 3;   // sub-samples per bin and axis
    Material mat;
    mat.eta = 1.55;
    mat.beta = 0.08;
    mat.alpha = alpha_deg * Pi / 180.0;
    mat.mu_a = {0.0, 0.0, 0.0};
    try {
        if (n_phi < 1 || n_theta < 1) throw Error("n_phi and n_theta must be positive");
        ProductModel<double> m(model == "deon2011" ? ProductModel<double>::DEon2011Kind : ProductModel<double>::NonSepKind, mat);
        Vec3<double> wi{std::sin(theta_i), std::cos(theta_i), 0.0};
        std::vector<double> img(size_t(5) * n_theta * n_phi, 0.0);
        for (int t = 0; t < n_theta; ++t) {
            double s0 = std::sin(-0.5 * Pi + Pi * t / n_theta), s1 = std::sin(-0.5 * Pi + Pi * (t + 1) / n_theta);
            for (int p = 0; p < n_phi; ++p) {
                double p0 = -Pi + TwoPi * p / n_phi, p1 = -Pi + TwoPi * (p + 1) / n_phi;
                double acc[5] = {};
                for (int a = 0; a < k; ++a)
                    for (int b = 0; b < k; ++b) {
                        double st = s0 + (s1 - s0) * (a + 0.5) / k, phi = p0 + (p1 - p0) * (b + 0.5) / k;
                        auto lobes = m.eval_lobes(wi, direction(std::asin(clamp(st, -1.0, 1.0)), phi));
                        for (int l = 0; l < 5; ++l) acc[l] += lobes[l][0];
                    }
                for (int l = 0; l < 5; ++l) img[(size_t(l) * n_theta + t) * n_phi + p] = acc[l] / (k * k);
            }
        }
        if (!write_npy(argv[1], img, 5, n_theta, n_phi)) {
            std::fprintf(stderr, "cannot write %s\n", argv[1]);
            return 1;
        }
    } catch (const Error& e) {
        std::fprintf(stderr, "fig2: %s\n", e.what());
        return 2;
    }
    return 0;
}
