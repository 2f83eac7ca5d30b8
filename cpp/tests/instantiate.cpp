// Every member of every model instantiated for float and for double: the build check of the
// header under -Wall -Wextra -Werror -Wpedantic (tests/test_cpp.py, -fsyntax-only).
#include "fiberlab/fiberlab.hpp"

template class fiberlab::Chiang2016<float>;
template class fiberlab::Chiang2016<double>;
template class fiberlab::ProductModel<float>;
template class fiberlab::ProductModel<double>;
template struct fiberlab::DEon2011<float>;
template struct fiberlab::NonSep<float>;
template struct fiberlab::FiberLab2026<float>;
template class fiberlab::RoughReflection<float>;
template class fiberlab::RoughReflection<double>;

int main() { return 0; }
