// fiberlab: light scattering from hair fibers, as a header-only C++17 library (docs/cpp.md).
//
// Models (each with eval(wi, wo) -> RGB, sample(wi, u) -> {wo, weight, pdf}, pdf(wi, wo)), all in
// fiberlab's fiber frame (axis +x, both directions pointing away from the fiber; docs/theory.md §0):
//
//   Chiang2016<Float>  pbrt-v4's / Mitsuba 3's hair model averaged over h      (chiang2016.hpp)
//   DEon2011<Float>    d'Eon et al. 2011, separable lobes                       (deon.hpp)
//   NonSep<Float>      d'Eon, Marschner & Hanika 2014, non-separable R, TT, TRT (deon.hpp)
//   FiberLab2026<Float> the rough cylinder's R, the simulator's energies and shapes (deon.hpp,
//                      fiberlab2026.hpp; reads the file of fiberlab.cpp.export_tables)
//
// A model is built from a Material (eta, beta, alpha, mu_a RGB) and its options; construction
// builds every table it reads, and evaluation is const, allocation-free and thread-safe. Bad
// parameters throw fiberlab::Error. Frames of pbrt-v4 and Mitsuba 3: docs/cpp.md §2.
#pragma once

#include "chiang2016.hpp"
#include "core.hpp"
#include "deon.hpp"
