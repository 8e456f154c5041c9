// Sample statistics and confidence bounds shared by the plant library statistical tests.
#pragma once

#include <cmath>
#include <cstddef>
#include <vector>

namespace aemc::plant::test {

/// Sample mean, unbiased sample variance, and the standard error of that variance estimated
/// from the data itself: sqrt((m4 - s^4) / n), m4 the fourth central sample moment (the
/// large-sample variance of s^2 for any distribution with a finite fourth moment).
struct Moments {
  double n = 0.0;
  double mean = 0.0;
  double var = 0.0;
  double var_se = 0.0;
};

inline Moments moments(const std::vector<double>& x) {
  Moments m;
  m.n = static_cast<double>(x.size());
  double sum = 0.0;
  for (double v : x) sum += v;
  m.mean = sum / m.n;
  double s2 = 0.0;
  double s4 = 0.0;
  for (double v : x) {
    const double d = v - m.mean;
    s2 += d * d;
    s4 += d * d * d * d;
  }
  m.var = s2 / (m.n - 1.0);
  const double m4 = s4 / m.n;
  const double pop_var = s2 / m.n;
  m.var_se = std::sqrt(std::fmax(m4 - pop_var * pop_var, 0.0) / m.n);
  return m;
}

/// Four standard errors: a true statistic falls outside with probability ~6e-5 (normal
/// approximation). The seeds are fixed, so a pass is reproducible; the bound says how much
/// of a departure from the setting the test is able to detect.
constexpr double kSigmas = 4.0;

}  // namespace aemc::plant::test
