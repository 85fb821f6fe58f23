// Finite-difference helpers shared by the layer tests: random vectors, a dot product and the central
// difference check, for double layers (nn/layers) and float ones (nn/).
#pragma once
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <vector>

#include "upperface/base/rng.hpp"

namespace test {

template <class T = double>
std::vector<T> randv(size_t n, upperface::train::Rng& r, double a = 1.0) {
  std::vector<T> v(n);
  for (auto& x : v) x = T((2 * r.uniform() - 1) * a);
  return v;
}

template <class T>
double dot(const std::vector<T>& a, const std::vector<T>& b) {
  double s = 0;
  for (size_t i = 0; i < a.size(); ++i) s += double(a[i]) * double(b[i]);
  return s;
}

// Central differences of f with respect to every entry of x, against the analytic gradient g. Float
// forwards need a larger step than double ones: eps 1e-2 keeps rounding noise near 1e-5 while the
// curvature error stays near 1e-4.
template <class T>
void check_grad(const char* what, std::vector<T>& x, const std::vector<T>& g,
                const std::function<double()>& f, double eps = sizeof(T) == 4 ? 1e-2 : 1e-6,
                double tol = sizeof(T) == 4 ? 2e-3 : 1e-6) {
  REQUIRE(g.size() == x.size());
  double worst = 0;
  for (size_t i = 0; i < x.size(); ++i) {
    const T keep = x[i];
    x[i] = T(keep + eps);
    const double fp = f();
    x[i] = T(keep - eps);
    const double fm = f();
    x[i] = keep;
    const double num = (fp - fm) / (2 * eps);
    worst = std::max(worst, std::abs(num - double(g[i])) / std::max(1.0, std::abs(num)));
  }
  INFO(what << ": worst relative error " << worst);
  CHECK(worst < tol);
}

}  // namespace test
