// Helpers for control tests: named tolerances and eigenvalue-set comparison.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <complex>
#include <functional>
#include <stdexcept>
#include <string>
#include <vector>

#include "aemc/control/controller_unit.h"
#include "aemc/control/types.h"

namespace aemc::control::testing {

/// The std::invalid_argument message f throws, or "" if it does not throw.
inline std::string ThrowMessage(const std::function<void()>& f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

/// A one-output measurement y at t_us (channel 0).
inline MeasurementIn Meas(std::int64_t t_us, double y) {
  MeasurementIn m;
  m.t_us = t_us;
  m.y = VecY::Constant(1, y);
  return m;
}

/// Matches each expected eigenvalue to the nearest unused actual one and returns the largest
/// distance (order-independent set comparison).
inline double EigenSetDistance(const CVecX& actual, const CVecX& expected) {
  std::vector<bool> used(static_cast<std::size_t>(actual.size()), false);
  double worst = 0.0;
  for (Eigen::Index i = 0; i < expected.size(); ++i) {
    double best = 1e300;
    Eigen::Index bj = -1;
    for (Eigen::Index j = 0; j < actual.size(); ++j) {
      if (used[static_cast<std::size_t>(j)]) continue;
      const double d = std::abs(actual(j) - expected(i));
      if (d < best) {
        best = d;
        bj = j;
      }
    }
    if (bj < 0) return 1e300;
    used[static_cast<std::size_t>(bj)] = true;
    worst = std::max(worst, best);
  }
  return worst;
}

/// Characteristic polynomial coefficients c_0..c_{n-1} of det(x I - A) (monic), by the
/// Faddeev-LeVerrier recursion: an independent route to the same polynomial as pole placement.
inline VecX CharPoly(const MatX& A) {
  const Eigen::Index n = A.rows();
  VecX c(n);
  MatX M = MatX::Zero(n, n);
  double prev = 1.0;  // c_n
  for (Eigen::Index k = 1; k <= n; ++k) {
    M = A * M;
    M.diagonal().array() += prev;
    prev = -(A * M).trace() / static_cast<double>(k);
    c(n - k) = prev;
  }
  return c;
}

/// Smallest distance between two members of a set (clustered poles are ill-conditioned).
inline double MinSeparation(const CVecX& v) {
  double s = 1e300;
  for (Eigen::Index i = 0; i < v.size(); ++i)
    for (Eigen::Index j = i + 1; j < v.size(); ++j) s = std::min(s, std::abs(v(i) - v(j)));
  return s;
}

inline CVecX ToC(const std::vector<std::complex<double>>& v) {
  CVecX c(static_cast<Eigen::Index>(v.size()));
  for (std::size_t i = 0; i < v.size(); ++i) c(static_cast<Eigen::Index>(i)) = v[i];
  return c;
}

inline std::vector<double> LogSweep(double lo, double hi, int n) {
  std::vector<double> out;
  for (int i = 0; i < n; ++i) {
    out.push_back(lo * std::pow(hi / lo, static_cast<double>(i) / (n - 1)));
  }
  return out;
}

}  // namespace aemc::control::testing
